"""The split-sum baseline engines ship today [Karis 2013], built faithfully.

Prefiltered radiance chain: a cube map of face ``F`` (128 by default) with
mips down to 1 x 1, ``M = log2(F) + 1`` levels; level ``k`` is filtered for
perceptual roughness ``r_k = k / (M - 1)`` (``alpha_k = r_k^2``, linear in
r as the glTF IBL sampler does), assuming ``n = v = r``.  Level 0 is the
source itself (a mirror).  For every texel direction ``N`` of level ``k >= 1``
(Filament's ``CubemapIBL`` estimator, re-derived):

    h_j   = GGX sample j (Hammersley point, pdf D(h) n.h over h)
    l_j   = 2 (N.h_j) h_j - N,          keep n.l_j > 0
    pdf_j = D(h_j) (n.h_j) / (4 v.h_j) = D(h_j) / 4       (n = v)
    lod_j = max(0, 1/2 log2(Omega_s / Omega_p) + 1),
            Omega_s = 1 / (S pdf_j),  Omega_p = 4 pi / (6 F^2)
    C(N)  = sum_j L_lod_j(l_j) n.l_j / sum_j n.l_j

with filtered importance sampling [Krivanek and Colbert 2008] reading the
box-filtered source chain at ``lod_j`` (+1 is their recommended bias).  The
sample set, weights and lods depend only on the level, never on the texel,
so they are built once per level and rotated into each texel's frame.

Runtime (what a shader does): ``lod = sqrt(alpha) (M - 1)``, a trilinear,
seamless cube lookup along ``r = reflect(-v, n)``, times ``F0 A + B`` from
the DFG LUT (:mod:`usd_shexp.model.brdf`).
"""

from __future__ import annotations

import os

import numpy as np

from usd_shexp.envmap import cubemap, exr_file
from usd_shexp.envmap.image_file import ImageFileError, open_image
from usd_shexp.atomic_write import write_bytes
from usd_shexp.model.brdf import dfg_table, ggx_d
from usd_shexp.envmap.environment import CUBE, Environment
from usd_shexp.model.probe import broadcast_inputs, reflect_frame
from usd_shexp.model.sampling import hammersley  # noqa: F401  (part of this module's interface)
from usd_shexp.baselines.prefilter import level_samples, prefilter_level  # noqa: F401  (part of this module's interface)

#: Bytes per texel of the supported encodings.
BYTES_PER_TEXEL = {"rgba16f": 8, "rgb16f": 6, "bc6h": 1}


def capture_face(env: Environment, largest: int = 128) -> int:
    """The split-sum face a capture supports: its own cube face (lat-long ``H x 2H``:
    the largest power of two <= ``H / 2``), at most ``largest`` (the engine's 128).
    A larger chain built from it would only upsample the capture."""
    size = env.data.shape[1] if env.layout == CUBE else env.data.shape[0] // 2
    return int(min(largest, 1 << max(int(size).bit_length() - 1, 0)))


def chain_levels(face_size: int) -> int:
    """Levels of a full chain from ``face_size`` down to 1: log2(F) + 1."""
    if face_size < 1 or face_size & (face_size - 1):
        raise ValueError(f"split-sum face size must be a power of two, got {face_size}")
    return int(np.log2(face_size)) + 1


class SplitSum:
    """A prefiltered cube chain plus the DFG LUT (see the module docstring).

    A chain from :meth:`from_environment` prefilters its levels on demand:
    :meth:`evaluate` builds the levels its lookups read (at the QA alphas
    0.25 ... 1.0 only levels ``log2(F) / 2`` and coarser, a few percent of
    the work of the full chain), :attr:`levels` and :meth:`save` build the
    rest.  Each level depends only on the source, so the values are those of
    the full chain whatever the order in which levels are built.
    """

    def __init__(self, levels: list[np.ndarray]):
        if not levels or levels[0].ndim != 4:
            raise ValueError("SplitSum needs at least one (6, F, F, 3) level")
        self._levels = [np.ascontiguousarray(l, dtype=np.float32) for l in levels]
        self.face_size = self._levels[0].shape[1]
        self._env, self._source, self._samples = None, None, 0
        self._chain = None

    @classmethod
    def from_environment(cls, env: Environment, face_size: int = 128, samples: int = 1024, alphas=None,
                         levels: dict | None = None) -> "SplitSum":
        """Prefilter ``env`` into a chain of face ``face_size``.

        ``alphas``: build now the levels that :meth:`evaluate` reads at these
        GGX alphas (None: none yet, each built when first needed).
        ``levels``: ``{k: (6, F/2^k, F/2^k, 3)}`` levels prefiltered before
        from the same ``env``, ``face_size`` and ``samples`` (a cache's, see
        :meth:`built_levels`); they are used as they are.
        """
        count = chain_levels(face_size)
        levels = {int(k): l for k, l in (levels or {}).items()}
        self = cls.__new__(cls)
        self._env, self._source, self._samples = env, None, int(samples)
        self.face_size = face_size
        self._levels = [None] * count
        for k, level in levels.items():
            if not 0 <= k < count or level.shape != (6, face_size >> k, face_size >> k, 3):
                raise ValueError(f"split-sum level {k} of shape {level.shape} does not fit a {face_size} chain")
            self._levels[k] = np.ascontiguousarray(level, dtype=np.float32)
        self._chain = None
        if alphas is not None:
            self._build(self.levels_for(alphas))
        return self

    def _cube_source(self) -> Environment:
        """The capture as a cube of this chain's face (level 0; what the levels are filtered from)."""
        if self._source is None:
            self._source = self._env.to_cube(self.face_size)
        return self._source

    def levels_for(self, alphas) -> list[int]:
        """Chain levels a runtime lookup reads at GGX ``alphas`` (floor and, off a level, ceil of the lod)."""
        lod = np.clip(np.sqrt(np.clip(np.asarray(alphas, dtype=np.float64).ravel(), 0.0, 1.0)) * (self.level_count - 1),
                      0.0, self.level_count - 1)
        lo = np.floor(lod).astype(np.int64)
        hi = np.where((lod > lo) & (lo < self.level_count - 1), lo + 1, lo)
        return sorted(set(lo.tolist()) | set(hi.tolist()))

    def built_levels(self) -> dict[int, np.ndarray]:
        """The levels built so far, ``{k: level}`` (level 0, the capture as a cube, once a lookup read it)."""
        return {k: l for k, l in enumerate(self._levels) if l is not None}

    def _build(self, wanted) -> None:
        missing = [k for k in wanted if self._levels[k] is None]
        if not missing:
            return
        count = self.level_count
        for k in missing:
            if k == 0:
                self._levels[0] = self._cube_source().data
                continue
            r = k / (count - 1)
            # prefilter_level compiled (usd_shexp.baselines.prefilter_kernel; the same values to float64 rounding)
            from usd_shexp.baselines.prefilter_kernel import prefilter_level as compiled_level

            self._levels[k] = compiled_level(self._cube_source(), self.face_size >> k, r * r, self._samples)
        self._chain = None

    @property
    def levels(self) -> list[np.ndarray]:
        """The full chain, ``levels[k]``: ``(6, F / 2^k, F / 2^k, 3)`` float32 (builds what is missing)."""
        self._build(range(self.level_count))
        return self._levels

    @property
    def chain(self) -> Environment:
        """The chain as a cube :class:`Environment` with these levels as its mips (the full chain)."""
        self._build(range(self.level_count))
        return self._lookup_chain()

    def _lookup_chain(self) -> Environment:
        """The chain for lookups; levels not built yet (level 0 included) are zeros that no lookup reads."""
        if self._chain is None:
            levels = [l if l is not None else np.zeros((6, self.face_size >> k, self.face_size >> k, 3), np.float32)
                      for k, l in enumerate(self._levels)]
            self._chain = Environment.from_cube_mips(levels)
        return self._chain

    @property
    def level_count(self) -> int:
        return len(self._levels)

    def evaluate(self, n, v, alpha, f0=None) -> np.ndarray:
        """Split-sum reflectance ``(N, 3)``: ``L_pref(r, lod) (F0 A + B)``.

        With ``f0`` None returns ``L_pref (A + B)``, the estimate of E0.
        """
        n, v, alpha, f0 = broadcast_inputs(n, v, alpha, f0)
        r, _, nv = reflect_frame(n, v)
        lod = np.sqrt(np.clip(alpha, 0.0, 1.0)) * (self.level_count - 1)
        self._build(self.levels_for(np.unique(alpha)))
        from usd_shexp.envmap.cube_kernels import cube_lookup  # Environment.lookup compiled: the same values

        pref = cube_lookup(self._lookup_chain(), r, lod)
        scale, bias = dfg_table().scale_bias(nv, alpha)
        if f0 is None:
            return pref * (scale + bias)[:, None]
        return pref * (f0 * scale[:, None] + bias[:, None])

    # -- memory -----------------------------------------------------------
    @staticmethod
    def texel_count(face_size: int = 128) -> int:
        """Texels of a full chain of ``face_size`` (6 faces, all levels)."""
        return 6 * sum((face_size >> k) ** 2 for k in range(chain_levels(face_size)))

    @staticmethod
    def nbytes_chain(face_size: int = 128, encoding: str = "rgba16f") -> int:
        """Bytes of a full chain.  ``rgba16f``: 8 B/texel; ``bc6h``: 16 B per 4x4
        block, levels smaller than a block still taking one block per face.

        method.md's figures (1,048,512 B RGBA16F and 131,064 B BC6H for face
        128) count the levels down to 2 x 2 at exactly 8 and 1 B/texel; the
        full chain to 1 x 1 adds 6 texels and BC6H block padding (< 0.2 %).
        """
        if encoding not in BYTES_PER_TEXEL:
            raise ValueError(f"unknown encoding {encoding!r}; choose one of {sorted(BYTES_PER_TEXEL)}")
        if encoding == "bc6h":
            return 6 * 16 * sum(max(1, (face_size >> k) // 4) ** 2 for k in range(chain_levels(face_size)))
        return SplitSum.texel_count(face_size) * BYTES_PER_TEXEL[encoding]

    def nbytes(self, encoding: str = "rgba16f") -> int:
        """Bytes of this chain stored as ``encoding``."""
        return self.nbytes_chain(self.face_size, encoding)

    # -- files ------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write an OpenEXR cube map (half, tiled) with the chain as its MIP levels, atomically.

        OpenEXR's MIP pyramid of a ``F x 6F`` image continues below ``1 x 6``
        (``1 x 3``, ``1 x 1``); those trailing levels are box-filtered
        padding, not part of the chain, and :meth:`load` ignores them.
        """
        import OpenImageIO as oiio

        path = os.fspath(path)
        images = [cubemap.to_image(l) for l in self.levels]
        while images[-1].shape[0] > 1:
            img = images[-1]
            h = max(1, img.shape[0] // 2)
            images.append(img[: 2 * h].reshape(h, 2, img.shape[1], 3).mean(axis=1).astype(np.float32))
        # made in memory, written by Python: a full disk raises instead of hanging OpenEXR (envmap.exr_file)
        data = exr_file.in_memory(lambda name: self._write_levels(oiio, path, name, images),
                                  sum(img.size for img in images) * 2)
        write_bytes(path, data)

    def _write_levels(self, oiio, path: str, tmp: str, images: list) -> None:
        """The MIP chain ``images`` as one tiled half-float EXR at ``tmp`` (errors name ``path``)."""
        out = oiio.ImageOutput.create("chain.exr")  # an OpenEXR writer, whatever ``tmp`` is named
        if out is None:
            raise OSError(f"{path}: cannot create an OpenEXR writer: {oiio.geterror()}")
        try:
            for k, img in enumerate(images):
                spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.HALF)
                spec.tile_width = spec.tile_height = 64
                spec.attribute("textureformat", "CubeFace Environment")
                spec.attribute("openexr:roundingmode", 0)
                spec.attribute("compression", "zip")
                spec.attribute("shexp:splitsum:levels", len(self.levels))
                spec.attribute("DateTime", "")  # no time stamp: same chain, same bytes
                if not out.open(tmp, spec, "Create" if k == 0 else "AppendMIPLevel") or not out.write_image(img):
                    raise OSError(f"{path}: failed writing MIP level {k}: {out.geterror()}")
            out.close()
        finally:
            del out  # the EXR is finalised when the writer is destroyed

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SplitSum":
        """Read a chain written by :meth:`save` (or any mipmapped cube EXR); ``path``: a file or an asset name
        (:mod:`usd_shexp.envmap.image_file`)."""
        import OpenImageIO as oiio

        path = os.fspath(path)
        levels = []
        try:
            with open_image(path) as inp:
                count = inp.spec().get_int_attribute("shexp:splitsum:levels", 0)
                k = 0
                while inp.seek_subimage(0, k):
                    spec = inp.spec()
                    if spec.height != 6 * spec.width or (count and k >= count):
                        break
                    px = inp.read_image(0, k, 0, 3, oiio.FLOAT)
                    if px is None:
                        raise ValueError(f"{path}: damaged MIP level {k}: {inp.geterror()}")
                    levels.append(cubemap.from_image(np.asarray(px, dtype=np.float32).reshape(spec.height, spec.width, 3)))
                    k += 1
        except ImageFileError as exc:
            raise ValueError(f"split-sum texture {exc}") from None
        if not levels:
            raise ValueError(f"{path}: not a cube map (expected F x 6F faces)")
        return cls(levels)


def exact_prefiltered_radiance(env: Environment, dirs: np.ndarray, alpha: float, chunk: int = 256) -> np.ndarray:
    """Continuous split-sum prefiltering by exact quadrature, ``(N, 3)``.

    With ``n = v = r``: ``C(r) = sum_t L_t w_t D(r.h_t) max(r.l_t, 0) /
    sum_t w_t D(r.h_t) max(r.l_t, 0)``, ``h_t = normalize(r + l_t)``: what the
    Monte Carlo prefilter estimates, without its sampling and filtering error.
    """
    d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    tex = env.texel_directions()
    lw = env.radiance().astype(np.float64) * env.solid_angles()[:, None]
    omega = env.solid_angles()
    out = np.empty((d.shape[0], 3))
    for start in range(0, d.shape[0], chunk):
        rl = d[start : start + chunk] @ tex.T
        nh = np.sqrt(np.maximum(0.5 * (1.0 + rl), 0.0))  # r.h for h = normalize(r + l)
        w = np.where(rl > 0, ggx_d(nh, max(alpha, 1e-6)) * rl, 0.0)
        out[start : start + chunk] = (w @ lw) / (w @ omega)[:, None]
    return out


class IdealSplitSum:
    """Split-sum with exact continuous prefiltering (no sampling, no mips).

    The yardstick for :class:`SplitSum`'s faithfulness: same ``n = v = r``
    assumption and DFG LUT, prefiltered radiance by exact quadrature.
    """

    def __init__(self, env: Environment):
        self.env = env

    def evaluate(self, n, v, alpha, f0=None) -> np.ndarray:
        n, v, alpha, f0 = broadcast_inputs(n, v, alpha, f0)
        r, _, nv = reflect_frame(n, v)
        pref = np.empty((n.shape[0], 3))
        for a in np.unique(alpha):
            sel = alpha == a
            pref[sel] = exact_prefiltered_radiance(self.env, r[sel], float(a))
        scale, bias = dfg_table().scale_bias(nv, alpha)
        if f0 is None:
            return pref * (scale + bias)[:, None]
        return pref * (f0 * scale[:, None] + bias[:, None])
