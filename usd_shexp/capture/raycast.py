"""Cube-map environment captures of a :class:`~usd_shexp.capture.scene.Scene` by ray casting with Embree.

:class:`CaptureRenderer` is built once per scene and reused for every probe:
the Embree BVH, the lighting of every surface (below) and the per-face-size
ray directions are probe-independent and computed once.

Light transport (all surfaces Lambertian, shaded two-sided)
-----------------------------------------------------------
Exitant radiance of a surface point ``x`` on the side facing the viewer::

    L_o(x) = L_e(x) + rho(x) / pi * E(x)

with ``L_e`` the material's emissiveColor, ``rho`` its diffuse albedo (constant
or texture at ``st``) and ``E`` the irradiance.  Because diffuse exitant
radiance does not depend on the viewer, ``E`` is computed once per scene at
*irradiance samples* and interpolated: the meshes are split until no edge is
longer than ``spacing`` (default 1/48 of the scene's bounding-box diagonal;
refinement stops short of 400,000 triangles), and the corners are clustered
by position (cells of ``spacing / 2``) and normal, so the sample count is
bounded by the scene's size in space, not its vertex count
(:mod:`usd_shexp.capture.irradiance`); each sample stores ``E`` for both sides.  At a
ray hit, ``E`` is the barycentric blend of the hit triangle's three corner
samples on the side the ray sees.

``E = E_direct + E_indirect``, estimated per sample and side:

* DistantLight: ``E_n max(0, n.l) V(l)`` with one shadow ray toward the light
  (``distant_samples`` uniform cone directions for discs wider than 1 degree).
* Sphere/Rect/DiskLight: ``light_samples`` stratified points per light; sphere
  lights by uniform sampling of the subtended cone,
  ``E ~ L Omega / K sum max(0, n.w_k) V_k``; rect and disk lights by uniform
  area sampling, ``E ~ L A / K sum max(0, n.w_k) max(0, -n_l.w_k) V_k / d_k^2``
  (one-sided: they emit along their local -Z).
* DomeLight peaks (a sun in an HDRI): up to 32 directional lights split off
  the dome's brightest texels, one shadow ray each (``_split_dome``).
* DomeLight remainder and interreflection: ``gather_samples`` cosine-distributed rays
  per sample and side (a Hammersley set, Cranley-Patterson-rotated per sample
  with the renderer's seed), ``E ~ pi / N sum_k L_in(w_k)``.  A ray that escapes
  sees the dome (counted in ``E_direct``); a ray that hits ``y`` sees
  ``L_o(y)``, which depends on ``E`` itself.  The hits are fixed, so one
  bounce is the sparse linear map
  ``E <- E_direct + pi/N sum_k (L_e(y_k) + rho(y_k)/pi E(y_k))`` (kept compact:
one corner sample per hit, duplicates summed; :mod:`usd_shexp.capture.irradiance`); ``bounces``
  = b applies it b times from ``E = E_direct`` (b = 0: direct light only;
  a closed emitting sphere of albedo rho then shows ``L_e (1 + rho + ... + rho^b)``).

Limits of the cache: irradiance varies linearly between samples, so shadow
edges and contact shadows are blurred over ``spacing``, and a sample hidden
under touching geometry darkens its neighbourhood slightly; textures are
sampled bilinearly without mip filtering (supersampling is the only
anti-aliasing).

Captures
--------
``capture`` casts ``supersample^2`` rays per cube texel, at the centres of a
regular sub-grid (optionally jittered within their cells, deterministically
for a seed) and averages them.  Rays that hit a surface return
``L_o``; rays that escape return the summed dome radiance.  Lights are seen
directly: sphere, rect and disk lights are intersected analytically (they do
not cast shadows on each other and are not in the BVH); a light whose solid
angle from the probe is below 64 sub-sample solid angles, and every
distant light whose disc is that small, is instead *splatted*: its power
``L Omega`` (``E_n`` for a distant light) is added to the texel containing its
centre when a shadow ray from the probe reaches it, so small bright lights keep
their energy in the capture instead of aliasing.  Lights separated by ``bake
--separate-lights`` (``DistantLight.in_captures`` False, a dome's separated
peak: ``DomeLight.visible``) are left out of what the probe sees directly;
they still light the surfaces.

Probe placement (inside geometry, distance, relocation) is
:mod:`usd_shexp.capture.placement`, over the same BVH (:attr:`CaptureRenderer.placement`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from usd_shexp.envmap import cubemap
from usd_shexp.capture.hit_shading import WRAP_CODES, hit_st, shade_rays, texel_means, texture_bilinear
from usd_shexp.capture.irradiance import LightingSolve
from usd_shexp.capture.placement import Placement
from usd_shexp.capture.scene import Scene
from usd_shexp.capture.tracer import Tracer, normalize, sample_texture

#: a light covering fewer sub-sample solid angles than this is splatted, not ray cast
_RESOLVE_SUBSAMPLES = 64


class CaptureRenderer(LightingSolve):
    """Renders cube-map captures of one scene from any probe position.

    Parameters (probe-independent, fixed at construction): ``spacing`` of the
    irradiance samples (world units; default bounding-box diagonal / 48),
    ``gather_samples`` cosine rays per sample and side (default 64),
    ``light_samples`` per area light and sample (default 16),
    ``distant_samples`` for distant lights wider than 1 degree (default 8),
    ``seed`` of the gather-ray rotations.
    """

    def __init__(
        self,
        scene: Scene,
        spacing: float | None = None,
        gather_samples: int = 64,
        light_samples: int = 16,
        distant_samples: int = 8,
        seed: int = 0,
    ):
        self.scene = scene
        self.gather_samples = int(gather_samples)
        self.light_samples = int(light_samples)
        self.distant_samples = int(distant_samples)
        self.seed = int(seed)
        lo, hi = scene.bounds()
        diag = float(np.linalg.norm(hi - lo))
        self.scale = diag if diag > 0 else 1.0
        self.eps = 1e-5 * self.scale
        self.spacing = float(spacing) if spacing else self.scale / 48.0
        self._build_geometry()
        self.tracer = Tracer(self.vertices, self.faces)
        self._emissive = np.array([m.emissive for m in scene.materials])
        self._face_albedo = np.array([m.diffuse for m in scene.materials], np.float32)[self.face_material]
        self._face_emissive = self._emissive.astype(np.float32)[self.face_material]
        self._normals32 = self.face_normals.astype(np.float32)
        self._textured = [i for i, m in enumerate(scene.materials) if m.texture is not None]
        self._sky_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._exitant_cache: dict[int, np.ndarray] = {}
        self._gather = None
        self._placement = None

    # -- shading helpers ------------------------------------------------------
    def _albedo(self, prim: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Diffuse albedo ``(N, 3)`` float32 at hits (prim, barycentrics u, v)."""
        out = self._face_albedo[prim]
        if not self._textured:
            return out
        mat = self.face_material[prim]
        for mi in self._textured:
            m = self.scene.materials[mi]
            sel = np.nonzero(mat == mi)[0]
            if len(sel) == 0:
                continue
            uv = np.empty((len(sel), 2), np.result_type(u, np.float32))
            hit_st(prim[sel], u[sel].astype(uv.dtype), v[sel].astype(uv.dtype), self.face_st, uv)
            texel = np.empty((len(sel), m.texture.shape[2]))  # tracer.sample_texture, compiled
            texture_bilinear(m.texture, uv, WRAP_CODES.get(m.wrap[0], 0), WRAP_CODES.get(m.wrap[1], 0), texel)
            out[sel] = texel * m.texture_scale + m.texture_bias
        return out

    def _side(self, prim: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """0 where a ray of direction ``dirs`` sees the front (+normal) side of ``prim``, else 1."""
        return (np.einsum("nc,nc->n", self.face_normals[prim], dirs) > 0).astype(np.int64)

    def _dome(self, dirs: np.ndarray) -> np.ndarray:
        """Dome radiance seen directly along ``dirs`` (a separated peak left out: ``DomeLight.visible``)."""
        out = np.zeros((len(dirs), 3))
        for d in self.scene.domes:
            if len(dirs):
                out += d.visible_radiance(dirs)
        return out

    # -- probe-dependent -----------------------------------------------------
    def _irradiance_flat(self, bounces: int) -> np.ndarray:
        """``(2S, 3)`` float32 irradiance, row ``side * S + sample``."""
        key = ("flat", int(bounces))
        if key not in self._exitant_cache:
            self._exitant_cache[key] = self.irradiance(bounces).reshape(-1, 3).astype(np.float32)
        return self._exitant_cache[key]

    def radiance(self, origin, dirs: np.ndarray, bounces: int = 1, sky: np.ndarray | None = None):
        """Radiance ``(N, 3)`` and hit distance ``(N,)`` (inf: escaped) along unit ``dirs`` ``(N, 3)`` from ``origin``.

        Surfaces and domes; ``sky`` ``(N, 3)``, when given, is the precomputed
        radiance of escaping rays.  Analytic lights are added by :meth:`capture`.
        """
        e = self._irradiance_flat(bounces)
        prim, t, u, v = self.tracer.first_hits(np.asarray(origin, np.float64), dirs)  # int32, float64, float32
        dirs32 = np.ascontiguousarray(dirs, np.float32)
        if sky is None:
            sky = np.zeros((len(dirs), 3), np.float32)
            miss = np.nonzero(prim < 0)[0]
            if len(miss) and self.scene.domes:
                sky[miss] = self._dome(dirs[miss])
        out = np.empty((len(dirs), 3), np.float32)
        e_hit = np.empty((len(dirs), 3), np.float32)
        shade_rays(prim, u, v, dirs32, np.ascontiguousarray(sky, np.float32),
                   self._normals32, self.corner_sample, len(self.sample_pos), e, self._face_emissive,
                   self._face_albedo, out, e_hit)
        if self._textured:  # textured faces: the albedo of their texture at the hit
            tex = np.nonzero(np.isin(self.face_material[np.maximum(prim, 0)], self._textured) & (prim >= 0))[0]
            if len(tex):
                hp = prim[tex]
                albedo = self._albedo(hp, u[tex], v[tex])
                out[tex] = self._face_emissive[hp] + albedo * (e_hit[tex] * np.float32(1 / np.pi))
        return out, t

    def capture(
        self, position, face_size: int = 64, bounces: int = 1, supersample: int = 2, seed: int = 0, jitter: bool = False
    ) -> np.ndarray:
        """Radiance cube ``(6, F, F, 3)`` float32 seen from ``position`` ``(3,)`` (OpenEXR cube order).

        ``supersample`` k: k x k rays per texel at the sub-cell centres (a render
        at ``kF`` box-downsampled); ``jitter`` moves each within its sub-cell,
        reproducibly for a ``seed`` (stratified sampling: less structured
        aliasing, more noise on smooth content).  ``bounces``: diffuse
        interreflections (module doc).  Deterministic.
        """
        p = np.asarray(position, np.float64).reshape(3)
        f, k = int(face_size), int(supersample)
        if f < 1 or k < 1:
            raise ValueError(f"face_size and supersample must be >= 1, got {face_size}, {supersample}")
        flat, sky = self._sky(f, k, bool(jitter), int(seed))
        rad, t = self.radiance(p, flat, bounces, sky)
        self._add_visible_lights(p, flat, t, rad, f, k)
        cube = _texel_means(rad, f, k)
        self._splat_small_lights(p, cube, f, k)
        return cube


    def _sky(self, f: int, k: int, jitter: bool, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Primary ray directions ``(N, 3)`` float32 and the probe-independent radiance of
        those rays if they escape ``(N, 3)``: domes plus distant-light discs large enough to resolve."""
        key = (f, k, jitter, seed if jitter else 0)  # no jitter: the seed changes nothing, one entry serves every probe
        if key not in self._sky_cache:
            dirs = _ray_directions(*key).reshape(-1, 3)
            sky = self._dome(dirs)
            thresh = _RESOLVE_SUBSAMPLES * self._sub_omega(f, k)
            for lt in self.scene.distant_lights:
                if lt.in_captures and 2 * np.pi * (1 - np.cos(lt.half_angle)) >= thresh:
                    sky[dirs @ lt.to_light >= np.cos(lt.half_angle)] += lt.disc_radiance
            if len(self._sky_cache) >= 4:
                self._sky_cache.pop(next(iter(self._sky_cache)))
            self._sky_cache[key] = (dirs.astype(np.float32), sky.astype(np.float32))
        return self._sky_cache[key]

    def _sub_omega(self, f: int, k: int) -> float:
        return 4 * np.pi / (6 * (f * k) ** 2)

    def _add_visible_lights(self, p, dirs, t, rad, f, k):
        """Sphere/rect/disk lights large enough to resolve, intersected analytically (nearest wins)."""
        thresh = _RESOLVE_SUBSAMPLES * self._sub_omega(f, k)
        for lt in self.scene.sphere_lights:
            oc = p - lt.center
            dist = np.linalg.norm(oc)
            if dist <= lt.radius or 2 * np.pi * (1 - np.sqrt(1 - (lt.radius / dist) ** 2)) < thresh:
                continue
            bq = dirs @ oc
            disc = bq * bq - (dist * dist - lt.radius**2)
            th = -bq - np.sqrt(np.maximum(disc, 0))
            sel = (disc > 0) & (th > 0) & (th < t)
            rad[sel] = lt.radiance
            t[sel] = th[sel]
        for lt in self.scene.planar_lights:
            omega, _ = _planar_solid_angle(lt, p)
            if omega < thresh:
                continue
            inv = np.linalg.inv(lt.local_to_world)
            lo = inv[:3, :3] @ p + inv[:3, 3]
            ld = dirs @ inv[:3, :3].T
            if lo[2] >= 0:  # viewer on the non-emitting side
                continue
            with np.errstate(divide="ignore", invalid="ignore"):
                th = -lo[2] / ld[:, 2]
            x = lo[0] + th * ld[:, 0]
            y = lo[1] + th * ld[:, 1]
            inside = lt.contains(x, y)
            sel = (th > 0) & np.isfinite(th) & inside & (th < t)
            rad[sel] = lt.radiance
            t[sel] = th[sel]

    def _splat_small_lights(self, p, cube, f, k):
        """Add the power of lights too small to resolve to the texel holding their centre (if visible)."""
        thresh = _RESOLVE_SUBSAMPLES * self._sub_omega(f, k)
        omega_texel = _face_solid_angles(f)
        items = []  # (direction, power (3,), distance or None)
        for lt in self.scene.distant_lights:
            omega = 2 * np.pi * (1 - np.cos(lt.half_angle))
            if omega < thresh and lt.in_captures:  # a separated light is the renderer's to draw
                items.append((lt.to_light, lt.illuminance, None))
        for lt in self.scene.sphere_lights:
            to_c = lt.center - p
            d = np.linalg.norm(to_c)
            if d <= lt.radius:
                continue
            omega = 2 * np.pi * (1 - np.sqrt(1 - (lt.radius / d) ** 2))
            if omega < thresh:
                items.append((to_c / d, lt.radiance * omega, d - lt.radius))
        for lt in self.scene.planar_lights:
            omega, c = _planar_solid_angle(lt, p)
            inv = np.linalg.inv(lt.local_to_world)
            if omega < thresh and (inv[:3, :3] @ p + inv[:3, 3])[2] < 0:
                d = np.linalg.norm(c - p)
                items.append(((c - p) / d, lt.radiance * omega, d))
        for w, power, dist in items:
            if not self.tracer.visible(p[None], w[None], None if dist is None else dist * (1 - 1e-4))[0]:
                continue
            face, s, t = cubemap.direction_to_face(w[None])
            col = min(int((s[0] + 1) * 0.5 * f), f - 1)
            row = min(int((t[0] + 1) * 0.5 * f), f - 1)
            cube[face[0], row, col] += power / omega_texel[row, col]

    # -- probe placement (usd_shexp.capture.placement) -----------------------------------
    @property
    def placement(self) -> Placement:
        """Inside / distance / relocation queries over this renderer's triangles and BVH."""
        if self._placement is None:
            self._placement = Placement(self.tracer, self.vertices, self.faces, self.face_normals,
                                        self.face_double_sided, self.scale)
        return self._placement

    def inside_geometry(self, points) -> np.ndarray:
        """True ``(N,)`` for points ``(N, 3)`` inside geometry (the back-face rule of :mod:`usd_shexp.capture.placement`)."""
        return self.placement.inside(points)

    def distance_to_geometry(self, points) -> np.ndarray:
        """Exact distance ``(N,)`` from points ``(N, 3)`` to the nearest triangle (inf if none)."""
        return self.placement.distance(points)


def _texel_means(rad: np.ndarray, f: int, k: int) -> np.ndarray:
    """Mean of each texel's ``k*k`` sub-rays: ``(6 F F k k, 3)`` -> ``(6, F, F, 3)`` float32.

    The sequential float32 sum of each texel's sub-rays divided in float64,
    in one compiled pass (:func:`usd_shexp.capture.hit_shading.texel_means`), bit
    for bit the k*k strided numpy adds it replaces.
    """
    out = np.empty((6 * f * f, 3), np.float32)
    texel_means(np.ascontiguousarray(rad, np.float32), k * k, out)  # compiled (usd_shexp.capture.hit_shading)
    return out.reshape(6, f, f, 3)


def _planar_solid_angle(lt, p: np.ndarray) -> tuple[float, np.ndarray]:
    """Small-light solid angle ``A cos / d^2`` of a planar light seen from ``p``, and its centre."""
    c = lt.local_to_world[:3, 3]
    to_c = c - p
    d2 = max(float(to_c @ to_c), 1e-30)
    return lt.area * abs(float(to_c @ lt.emit_normal)) / d2**1.5, c


@lru_cache(maxsize=8)
def _face_solid_angles(face_size: int) -> np.ndarray:
    """:func:`usd_shexp.envmap.cubemap.texel_solid_angles` of one face ``(F, F)``, read-only (the same for all six)."""
    out = cubemap.texel_solid_angles(face_size)[0].copy()
    out.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _ray_directions(face_size: int, supersample: int, jitter: bool, seed: int) -> np.ndarray:
    """Unit ray directions ``(6, F, F, k*k, 3)``: the k x k sub-cell centres of every texel
    (a render at ``kF`` box-downsampled), each moved uniformly within its sub-cell when ``jitter``."""
    f, k = face_size, supersample
    if jitter:
        offset = np.random.default_rng(seed).random((6, f, f, k * k, 2))
    else:
        offset = np.full((6, f, f, k * k, 2), 0.5)
    sub = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="xy"), -1).reshape(k * k, 2)
    col = np.arange(f)[None, None, :, None]
    row = np.arange(f)[None, :, None, None]
    s = (col + (sub[:, 0] + offset[..., 0]) / k) * (2.0 / f) - 1.0
    t = (row + (sub[:, 1] + offset[..., 1]) / k) * (2.0 / f) - 1.0
    dirs = np.stack([cubemap.face_directions(i, s[i], t[i]) for i in range(6)])
    out = normalize(dirs)
    out.setflags(write=False)
    return out
