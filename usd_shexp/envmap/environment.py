"""`Environment`: distant radiance on the sphere, as a lat-long or a cube map.

Radiance is linear RGB in the working space ``lin_rec709_scene`` (W sr^-1 m^-2
up to the capture's scale), piecewise constant over texels.  Geometry
conventions: :mod:`usd_shexp.envmap.latlong` and :mod:`usd_shexp.envmap.cubemap`.

The mip chain is a solid-angle-weighted box filter (level k+1 texel =
area-weighted mean of its 2 x 2 children), computed with OpenImageIO's box
resize.  :meth:`Environment.lookup` filters bilinearly within a level (lat-long:
wrapping in longitude; cube: seamless across faces through a one-texel border
copied from the neighbouring faces) and linearly between levels.
"""

from __future__ import annotations

import os
import warnings
from functools import cached_property, lru_cache

import numpy as np

from usd_shexp.envmap import colorspace, cubemap, latlong
from usd_shexp.envmap.latlong import stretch_latlong
from usd_shexp.atomic_write import write_bytes
from usd_shexp.envmap import exr_file
from usd_shexp.envmap.image_file import ImageFileError, read_image

LATLONG, CUBE = "latlong", "cube"


class EnvironmentInputError(ValueError):
    """Bad environment input; the message names the file and the problem."""


def _box_reduce(img: np.ndarray, k: int = 2) -> np.ndarray:
    """``k``x box downsample of ``(H, W, C)`` with OpenImageIO (exact k x k means; H, W multiples of k)."""
    import OpenImageIO as oiio

    h, w, c = img.shape
    buf = oiio.ImageBuf(np.ascontiguousarray(img, dtype=np.float32))
    out = oiio.ImageBufAlgo.resize(buf, filtername="box", roi=oiio.ROI(0, w // k, 0, h // k, 0, 1, 0, c), nthreads=1)
    return out.get_pixels(oiio.FLOAT).reshape(h // k, w // k, c)


@lru_cache(maxsize=16)
def _cube_border_index(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gather indices (face, row, col) filling a padded ``(6, F+2, F+2)`` face set.

    Interior texels map to themselves; each border texel takes the texel of
    the neighbouring face that contains its (extrapolated) centre direction.
    """
    c = (np.arange(-1, size + 1) + 0.5) * (2.0 / size) - 1.0
    s, t = np.meshgrid(c, c, indexing="xy")
    dirs = np.stack([cubemap.face_directions(f, s, t) for f in range(6)])
    face, fs, ft = cubemap.direction_to_face(dirs)
    col = np.clip(np.floor((fs + 1.0) * 0.5 * size), 0, size - 1).astype(np.int64)
    row = np.clip(np.floor((ft + 1.0) * 0.5 * size), 0, size - 1).astype(np.int64)
    inner = (slice(None), slice(1, size + 1), slice(1, size + 1))
    face[inner] = np.arange(6)[:, None, None]
    row[inner] = np.arange(size)[None, :, None]
    col[inner] = np.arange(size)[None, None, :]
    return face, row, col


@lru_cache(maxsize=32)
def _texel_grid(what: str, layout: str, shape: tuple[int, ...]) -> np.ndarray:
    """``texel_directions`` or ``texel_solid_angles`` of a layout and shape, computed once (read-only)."""
    module = latlong if layout == LATLONG else cubemap
    array = getattr(module, f"texel_{what}")(*((shape[0], shape[1]) if layout == LATLONG else (shape[1],)))
    array.flags.writeable = False
    return array


def _solid_angles(layout: str, shape: tuple[int, ...]) -> np.ndarray:
    grid = _texel_grid if np.prod(shape) <= 1 << 18 else _texel_grid.__wrapped__  # kept: grids up to 256k texels
    return grid("solid_angles", layout, tuple(shape))


def _directions(layout: str, shape: tuple[int, ...]) -> np.ndarray:
    grid = _texel_grid if np.prod(shape) <= 1 << 18 else _texel_grid.__wrapped__
    return grid("directions", layout, tuple(shape))


class Environment:
    """Distant radiance, ``data``: lat-long ``(H, W, 3)`` or cube ``(6, F, F, 3)`` float32."""

    def __init__(self, data: np.ndarray, layout: str, source: str | None = None):
        data = np.ascontiguousarray(data, dtype=np.float32)
        if layout == LATLONG:
            if data.ndim != 3 or data.shape[2] != 3 or data.shape[1] != 2 * data.shape[0]:
                raise EnvironmentInputError(
                    f"{source or 'lat-long array'}: a lat-long environment is (H, 2H, 3); got shape {data.shape}"
                )
        elif layout == CUBE:
            if data.ndim != 4 or data.shape[0] != 6 or data.shape[1] != data.shape[2] or data.shape[3] != 3:
                raise EnvironmentInputError(
                    f"{source or 'cube array'}: a cube environment is (6, F, F, 3); got shape {data.shape}"
                )
        else:
            raise ValueError(f"layout must be {LATLONG!r} or {CUBE!r}, got {layout!r}")
        if not np.all(np.isfinite(data)):
            raise EnvironmentInputError(f"{source or 'array'}: environment contains NaN or Inf radiance")
        self.data = data
        self.layout = layout
        self.source = source

    # -- construction -------------------------------------------------------
    @classmethod
    def from_latlong(cls, array, source: str | None = None) -> "Environment":
        """From an ``(H, 2H, 3)`` array (extra channels beyond RGB are dropped)."""
        a = np.asarray(array, dtype=np.float32)
        if a.ndim == 3 and a.shape[2] > 3:
            a = a[..., :3]
        return cls(a, LATLONG, source)

    @classmethod
    def from_cube(cls, array, source: str | None = None) -> "Environment":
        """From ``(6, F, F, 3)`` faces or a ``(6F, F, 3)`` OpenEXR-stacked image."""
        a = np.asarray(array, dtype=np.float32)
        if a.ndim == 3:
            a = cubemap.from_image(a)
        if a.ndim == 4 and a.shape[3] > 3:
            a = a[..., :3]
        return cls(a, CUBE, source)

    @classmethod
    def from_cube_mips(cls, levels: list[np.ndarray], source: str | None = None) -> "Environment":
        """A cube whose mip chain is given (e.g. a prefiltered chain), not box-filtered.

        ``levels[k]``: ``(6, F / 2^k, F / 2^k, 3)``.
        """
        env = cls(levels[0], CUBE, source)
        for k, lvl in enumerate(levels[1:], 1):
            if lvl.shape != (6, env.shape[1] >> k, env.shape[1] >> k, 3):
                raise EnvironmentInputError(f"{source or 'cube chain'}: level {k} has shape {lvl.shape}")
        env.__dict__["mips"] = [np.ascontiguousarray(l, dtype=np.float32) for l in levels]
        return env

    @classmethod
    def constant(cls, rgb, face_size: int = 32) -> "Environment":
        """A uniform environment of radiance ``rgb`` (scalar or 3 values)."""
        value = np.broadcast_to(np.asarray(rgb, dtype=np.float32), (3,))
        return cls(np.broadcast_to(value, (6, face_size, face_size, 3)), CUBE, "constant")

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        color_space: str | None = None,
        layout: str | None = None,
        nonfinite: str = "error",
        working_space: str = colorspace.WORKING_SPACE,
        stretch: bool = False,
    ) -> "Environment":
        """Read an environment image through OpenImageIO (:func:`usd_shexp.envmap.image_file.read_image`).

        ``path``: a file, or an asset name the installed asset reader opens
        (``shot.usdz[sky.exr]``; :mod:`usd_shexp.envmap.image_file`).
        ``layout``: ``'latlong'`` or ``'cube'``; detected when None from the
        file's ``envmap`` attribute (OIIO ``textureformat``) or its shape
        (height 6 x width is a cube, width 2 x height a lat-long).
        ``color_space``: the file's colour space (USD token or OCIO name;
        ``'auto'``: float data linear, integer data sRGB, as USD's
        ``sourceColorSpace`` "auto"); None means the file is already in ``working_space``
        (``lin_rec709_scene`` unless told otherwise).  ``nonfinite``: ``'error'`` (default)
        or ``'zero'`` to replace NaN/Inf by 0 with a warning.  Negative
        radiance is clamped to 0 with a warning that counts the pixels.
        ``stretch``: a lat-long that is not twice as wide as tall is mapped by
        its texture coordinates, as renderers map a DomeLight's texture
        (:func:`usd_shexp.envmap.latlong.stretch_latlong`), with a warning; otherwise it is an error.
        """
        path = os.fspath(path)
        try:
            image = read_image(path, channels=3, rgb=True)
        except ImageFileError as exc:
            raise EnvironmentInputError(str(exc)) from None
        pixels, height, width = image.pixels, image.pixels.shape[0], image.pixels.shape[1]
        if color_space == "auto":
            color_space = image.data_color_space
        if layout is None:
            layout = CUBE if "cube" in image.textureformat.lower() or height == 6 * width else LATLONG
        if layout == CUBE and height != 6 * width:
            raise EnvironmentInputError(f"{path}: a cube map is F wide and 6F tall; got {width} x {height}")
        if layout == LATLONG and width != 2 * height and not stretch:
            raise EnvironmentInputError(f"{path}: a lat-long environment is twice as wide as tall; got {width} x {height}")
        bad = ~np.isfinite(pixels)
        if bad.any():
            count = int(bad.any(axis=-1).sum())
            if nonfinite != "zero":
                raise EnvironmentInputError(
                    f"{path}: {count} pixel(s) hold NaN or Inf radiance (pass nonfinite='zero' to replace them by 0)"
                )
            warnings.warn(f"{path}: replaced NaN/Inf in {count} pixel(s) by 0", stacklevel=2)
            pixels = np.where(bad, 0.0, pixels).astype(np.float32)
        if color_space is not None:
            try:
                pixels = colorspace.convert(pixels, color_space, working_space)
            except colorspace.ColorSpaceError as exc:
                raise EnvironmentInputError(f"{path}: {exc}") from None
        neg = pixels < 0
        if neg.any():
            warnings.warn(f"{path}: clamped negative radiance to 0 in {int(neg.any(axis=-1).sum())} pixel(s)", stacklevel=2)
            pixels = np.maximum(pixels, 0.0)
        if layout == CUBE:
            return cls(cubemap.from_image(pixels), CUBE, path)
        if pixels.shape[1] != 2 * pixels.shape[0]:
            pixels = stretch_latlong(pixels)
            warnings.warn(f"{path}: a lat-long texture of {width} x {height} is not twice as wide as "
                          f"tall; mapped by its (u, v) as renderers do (resampled to {pixels.shape[1]} x "
                          f"{pixels.shape[0]})", stacklevel=2)
        return cls(pixels, LATLONG, path)

    def save(self, path: str | os.PathLike, dtype: str = "half") -> None:
        """Write an OpenEXR file atomically; ``dtype``: ``'half'`` or ``'float'``.

        Cube maps are written OpenEXR-style (six faces stacked vertically, ``envmap=cube``, one
        tile a face up to 64 x 64), lat-longs with ``envmap=latlong``: OpenImageIO makes the file
        in memory and Python writes it (:mod:`usd_shexp.envmap.exr_file`), so a full disk or a
        file-size limit raises ``OSError`` (OpenImageIO's tiled writer never returns there)."""
        path = os.fspath(path)
        if not path.lower().endswith(".exr"):
            raise ValueError(f"{path}: an environment is saved as OpenEXR (.exr)")
        write_bytes(path, self.to_exr(dtype))

    def to_exr(self, dtype: str = "half") -> bytes:
        """The bytes of the OpenEXR file :meth:`save` writes (:func:`usd_shexp.envmap.exr_file.encode`)."""
        img = cubemap.to_image(self.data) if self.layout == CUBE else self.data
        return exr_file.encode(img, dtype, self.layout)

    # -- geometry -----------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        return self.data.shape[:-1]

    @property
    def texel_count(self) -> int:
        return int(np.prod(self.shape))

    def texel_directions(self) -> np.ndarray:
        """Unit texel-centre directions, flattened ``(T, 3)``."""
        return _directions(self.layout, self.shape).reshape(-1, 3)

    def solid_angles(self) -> np.ndarray:
        """Exact texel solid angles, flattened ``(T,)``; they sum to 4 pi."""
        return _solid_angles(self.layout, self.shape).reshape(-1)

    def radiance(self) -> np.ndarray:
        """Texel radiance, flattened ``(T, 3)`` float32."""
        return self.data.reshape(-1, 3)

    def mean_radiance(self) -> np.ndarray:
        """Solid-angle mean radiance ``(3,)`` = (1/4pi) integral L dw."""
        w = self.solid_angles()
        return (w @ self.radiance().astype(np.float64)) / w.sum()

    # -- mip chain and lookup -------------------------------------------------
    @cached_property
    def mips(self) -> list[np.ndarray]:
        """Solid-angle-weighted box mip chain, level 0 = ``data``."""
        return self._box_chain()

    def _box_chain(self, stop: int = 1) -> list[np.ndarray]:
        """The solid-angle-weighted mip chain down to ``stop`` texels per edge (or the last even level);
        with ``stop > 1`` and ``size / stop = 2^k``, one ``2^k x`` box step: only ``[data, stop]`` are made."""
        levels = [self.data]
        while True:
            cur = levels[-1]
            size = cur.shape[0] if self.layout == LATLONG else cur.shape[1]
            if size <= stop or size < 2 or size % 2:
                break
            k = size // stop if stop > 1 and size % stop == 0 and (size // stop) & (size // stop - 1) == 0 else 2
            omega = _solid_angles(self.layout, cur.shape[:-1])[..., None]
            stacked = np.concatenate([cur * omega, omega], axis=-1)
            if self.layout == CUBE:
                small = cubemap.from_image(_box_reduce(cubemap.to_image(stacked), k))
            else:
                small = _box_reduce(stacked, k)
            levels.append((small[..., :3] / np.maximum(small[..., 3:], 1e-30)).astype(np.float32))
        return levels

    @property
    def max_lod(self) -> int:
        return len(self.mips) - 1

    @cached_property
    def _padded(self) -> list[np.ndarray]:
        if self.layout != CUBE:
            return self.mips
        return [m[_cube_border_index(m.shape[1])] for m in self.mips]

    def texel_solid_angle(self, lod: float = 0.0) -> float:
        """Mean texel solid angle (sr) at mip level ``lod``: 4 pi / T / 4^lod."""
        return 4.0 * np.pi / self.texel_count / 4.0 ** lod

    def bilinear(self, level: int, d: np.ndarray) -> np.ndarray:
        """Bilinear radiance ``(N, 3)`` of mip ``level`` along unit directions ``(N, 3)``."""
        img = self._padded[level]
        if self.layout == LATLONG:
            h, w = img.shape[:2]
            x, y = latlong.direction_to_pixel(d, h, w)
            x, y = x - 0.5, np.clip(y - 0.5, 0.0, h - 1.0)
            x0 = np.floor(x).astype(np.int64)
            y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
            fx, fy = (x - x0)[:, None], (y - y0)[:, None]
            x0, x1 = np.mod(x0, w), np.mod(x0 + 1, w)
            y1 = np.minimum(y0 + 1, h - 1)
            top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
            bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
            return top * (1 - fy) + bot * fy
        return self.cube_bilinear(level, *cubemap.direction_to_face(d))

    def cube_bilinear(self, level: int, face: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Seamless bilinear radiance of cube mip ``level`` at face coordinates.

        ``face, s, t`` from :func:`usd_shexp.envmap.cubemap.direction_to_face` (shared
        between levels by callers that sample several).  Returns ``(N, 3)``.
        """
        img = self._padded[level]
        p = img.shape[1]
        size = p - 2
        x = (s + 1.0) * (0.5 * size) + 0.5  # padded coordinates: texel i's centre at i + 1.5
        y = (t + 1.0) * (0.5 * size) + 0.5
        x0 = np.minimum(x.astype(np.int64), size)
        y0 = np.minimum(y.astype(np.int64), size)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        flat = img.reshape(-1, 3)
        i00 = (face * p + y0) * p + x0
        c00, c01 = np.take(flat, i00, axis=0), np.take(flat, i00 + 1, axis=0)
        c10, c11 = np.take(flat, i00 + p, axis=0), np.take(flat, i00 + p + 1, axis=0)
        top = c00 + (c01 - c00) * fx
        bot = c10 + (c11 - c10) * fx
        return top + (bot - top) * fy

    def lookup_nearest(self, dirs: np.ndarray) -> np.ndarray:
        """Radiance of the level-0 texel containing each direction, ``(N, 3)``."""
        d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
        if self.layout == LATLONG:
            h, w = self.data.shape[:2]
            x, y = latlong.direction_to_pixel(d, h, w)
            return self.data[np.clip(y.astype(np.int64), 0, h - 1), np.clip(x.astype(np.int64), 0, w - 1)].astype(np.float64)
        size = self.data.shape[1]
        face, s, t = cubemap.direction_to_face(d)
        col = np.clip(np.floor((s + 1.0) * 0.5 * size).astype(np.int64), 0, size - 1)
        row = np.clip(np.floor((t + 1.0) * 0.5 * size).astype(np.int64), 0, size - 1)
        return self.data[face, row, col].astype(np.float64)

    def lookup(self, dirs: np.ndarray, lod=0.0) -> np.ndarray:
        """Filtered radiance ``(N, 3)`` (float64) along directions ``(N, 3)``.

        ``lod``: scalar or ``(N,)`` mip level, clamped to ``[0, max_lod]``;
        bilinear within a level, linear between levels (trilinear).
        """
        d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
        lod = np.clip(np.broadcast_to(np.asarray(lod, dtype=np.float64), d.shape[:1]), 0.0, self.max_lod)
        lo = np.floor(lod).astype(np.int64)
        frac = (lod - lo)[:, None]
        out = np.zeros((d.shape[0], 3))
        for level in np.unique(lo):
            sel = lo == level
            a = self.bilinear(level, d[sel])
            if level < self.max_lod:
                f = frac[sel]
                if np.any(f > 0):
                    a = a * (1 - f) + self.bilinear(level + 1, d[sel]) * f
            out[sel] = a
        return out

    # -- resampling -----------------------------------------------------------
    def _resample(self, layout: str, shape: tuple[int, ...], supersample: int) -> np.ndarray:
        """Area-averaged radiance on a new grid, by ``k x k`` sub-texel lookups.

        Each sub-sample reads the mip whose texel matches the sub-sample
        spacing, weighted by its solid angle within the target texel.
        """
        k = supersample
        if layout == LATLONG:
            h, w = shape
            sub = latlong.texel_directions(h * k, w * k)
            omega = latlong.texel_solid_angles(h * k, w * k)
        else:
            f = shape[1]
            sub = cubemap.texel_directions(f * k)
            omega = cubemap.texel_solid_angles(f * k)
        t_sub = omega.size
        lod = max(0.0, 0.5 * np.log2(self.texel_count / t_sub))
        val = self.lookup(sub.reshape(-1, 3), lod).reshape(sub.shape)
        if layout == LATLONG:
            wv = (val * omega[..., None]).reshape(h, k, w, k, 3).sum((1, 3))
            ws = omega.reshape(h, k, w, k).sum((1, 3))
        else:
            wv = (val * omega[..., None]).reshape(6, f, k, f, k, 3).sum((2, 4))
            ws = omega.reshape(6, f, k, f, k).sum((2, 4))
        return (wv / ws[..., None]).astype(np.float32)

    def to_latlong(self, height: int, supersample: int = 4) -> "Environment":
        """This environment as a ``height x 2 height`` lat-long, area-averaged.

        A lat-long source whose height is ``height * 2^k`` uses its exact mip.
        """
        if self.layout == LATLONG:
            for m in self.mips:
                if m.shape[0] == height:
                    return Environment(m, LATLONG, self.source)
        else:  # a cube: the same resampling, compiled (usd_shexp.envmap.cube_kernels)
            from usd_shexp.envmap.cube_kernels import cube_to_latlong  # numba: compiled on first use

            return Environment(cube_to_latlong(self, height, supersample), LATLONG, self.source)
        return Environment(self._resample(LATLONG, (height, 2 * height), supersample), LATLONG, self.source)

    def to_cube(self, face_size: int, supersample: int = 4) -> "Environment":
        """This environment as a cube of ``face_size``, area-averaged.

        A cube source whose face is ``face_size * 2^k`` uses its exact mip.
        """
        if self.layout == CUBE:
            chain = self.__dict__.get("mips")
            if chain is None:  # the chain down to face_size only, kept for the next call
                chain = self.__dict__.setdefault("_chains", {}).get(face_size)
                chain = self.__dict__["_chains"][face_size] = chain or self._box_chain(stop=face_size)
            for k, m in enumerate(chain):
                if m.shape[1] == face_size:
                    out = Environment(m, CUBE, self.source)
                    if "mips" in self.__dict__:
                        out.__dict__["mips"] = self.mips[k:]  # the box chain of mip k is the rest of this one
                    return out
        return Environment(self._resample(CUBE, (6, face_size, face_size), supersample), CUBE, self.source)

    def __repr__(self) -> str:
        return f"Environment({self.layout}, {self.shape}, source={self.source!r})"
