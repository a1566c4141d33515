"""Cube-map environment captures of a :class:`~usd_shexp.scene.Scene` by ray casting with Embree.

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
refinement stops short of 400,000 triangles),
every distinct (position, normal) of the split mesh is a sample, and each
sample stores ``E`` for both sides.  At a ray hit, ``E`` is the barycentric
blend of the hit triangle's three corner samples on the side the ray sees.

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
  ``E <- E_direct + pi/N sum_k (L_e(y_k) + rho(y_k)/pi E(y_k))``; ``bounces``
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
their energy in the capture instead of aliasing.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import cubemap
from .scene import Scene

_ESCAPE = -1
#: a light covering fewer sub-sample solid angles than this is splatted, not ray cast
_RESOLVE_SUBSAMPLES = 64
#: refinement for the irradiance samples stops before the mesh would exceed this many triangles
_MAX_REFINED_TRIANGLES = 400_000
#: at most this many of the dome's brightest texels are lit with shadow rays (see _split_dome)
_DOME_PEAKS = 32


def _hammersley(n: int) -> np.ndarray:
    """``(n, 2)`` Hammersley points in [0, 1)^2 (radical inverse base 2)."""
    i = np.arange(n, dtype=np.uint64)
    bits = i.copy()
    rev = np.zeros(n, dtype=np.uint64)
    for _ in range(32):
        rev = (rev << np.uint64(1)) | (bits & np.uint64(1))
        bits >>= np.uint64(1)
    return np.stack([(np.arange(n) + 0.5) / n, rev.astype(np.float64) / 2.0**32], axis=-1)


def _onb(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent frames ``(t, b)`` for unit normals ``(N, 3)`` (Duff et al. 2017)."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], -1)
    bb = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], -1)
    return t, bb


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _wrap(i: np.ndarray, n: int, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Texel indices and a 0/1 validity mask for UsdUVTexture wrap ``mode``."""
    if mode == "clamp":
        return np.clip(i, 0, n - 1), np.ones(i.shape, bool)
    if mode == "mirror":
        m = np.mod(i, 2 * n)
        return np.where(m < n, m, 2 * n - 1 - m), np.ones(i.shape, bool)
    if mode == "black":
        return np.clip(i, 0, n - 1), (i >= 0) & (i < n)
    return np.mod(i, n), np.ones(i.shape, bool)


def sample_texture(tex: np.ndarray, st: np.ndarray, wrap=("repeat", "repeat")) -> np.ndarray:
    """Bilinear lookup of ``(H, W, C)`` texture at ``st`` ``(N, 2)``; USD ``t = 0`` is the bottom row."""
    h, w = tex.shape[:2]
    x = st[:, 0] * w - 0.5
    y = (1.0 - st[:, 1]) * h - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    out = 0.0
    for dx, wx in ((0, 1 - fx), (1, fx)):
        xi, mx = _wrap(x0 + dx, w, wrap[0])
        for dy, wy in ((0, 1 - fy), (1, fy)):
            yi, my = _wrap(y0 + dy, h, wrap[1])
            out = out + tex[yi, xi] * (wx * wy * (mx & my)[:, None])
    return out


class _Tracer:
    """One Embree scene over world triangles; float32 rays, first-hit queries."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.scene = rtcore_scene.EmbreeScene()
        self.empty = len(faces) == 0
        if not self.empty:
            self._mesh = TriangleMesh(self.scene, vertices.astype(np.float32), faces.astype(np.int32))

    def intersect(self, origins, dirs):
        """``(prim (N,) int, t (N,), u (N,), v (N,))``; prim = -1 where the ray escapes."""
        n = len(dirs)
        if self.empty or n == 0:
            z = np.zeros(n)
            return np.full(n, _ESCAPE, np.int64), np.full(n, np.inf), z, z
        o = np.ascontiguousarray(np.broadcast_to(origins, dirs.shape), np.float32)
        r = self.scene.run(o, np.ascontiguousarray(dirs, np.float32), output=1)
        prim = r["primID"].astype(np.int64)
        t = np.where(prim >= 0, r["tfar"], np.inf).astype(np.float64)
        return prim, t, r["u"].astype(np.float64), r["v"].astype(np.float64)

    def visible(self, origins, dirs, tmax=None) -> np.ndarray:
        """True where nothing is hit within ``tmax`` (default: infinity)."""
        n = len(dirs)
        if self.empty or n == 0:
            return np.ones(n, bool)
        o = np.ascontiguousarray(np.broadcast_to(origins, dirs.shape), np.float32)
        d = np.ascontiguousarray(dirs, np.float32)
        if tmax is None:
            occ = self.scene.run(o, d, query="OCCLUDED")
        else:
            dist = np.ascontiguousarray(np.broadcast_to(tmax, (n,)), np.float32)
            occ = self.scene.run(o, d, dists=dist, query="OCCLUDED")
        return occ < 0


def _refine(tri, material, st, spacing, max_triangles=_MAX_REFINED_TRIANGLES):
    """Midpoint-split triangles ``(F, 3, 3)`` with an edge longer than ``spacing``.

    Face-varying ``st`` ``(F, 3, 2)`` and per-face ``material`` follow; at most
    12 rounds, and no round that would exceed ``max_triangles``.
    """
    for _ in range(12):
        edges = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=-1).max(axis=1)
        big = edges > spacing
        if not big.any() or len(tri) + 3 * int(big.sum()) > max_triangles:
            break
        t, s = tri[big], st[big]
        mids = [(t + np.roll(t, -1, axis=1)) / 2]  # midpoints of edges 01, 12, 20
        smid = (s + np.roll(s, -1, axis=1)) / 2
        m01, m12, m20 = mids[0][:, 0], mids[0][:, 1], mids[0][:, 2]
        s01, s12, s20 = smid[:, 0], smid[:, 1], smid[:, 2]
        new_t = np.concatenate(
            [
                np.stack([t[:, 0], m01, m20], 1),
                np.stack([m01, t[:, 1], m12], 1),
                np.stack([m20, m12, t[:, 2]], 1),
                np.stack([m01, m12, m20], 1),
            ]
        )
        new_s = np.concatenate(
            [
                np.stack([s[:, 0], s01, s20], 1),
                np.stack([s01, s[:, 1], s12], 1),
                np.stack([s20, s12, s[:, 2]], 1),
                np.stack([s01, s12, s20], 1),
            ]
        )
        tri = np.concatenate([tri[~big], new_t])
        st = np.concatenate([st[~big], new_s])
        material = np.concatenate([material[~big], np.tile(material[big], 4)])
    return tri, material, st


class CaptureRenderer:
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
        self.tracer = _Tracer(self.vertices, self.faces)
        self._emissive = np.array([m.emissive for m in scene.materials])
        self._face_albedo = np.array([m.diffuse for m in scene.materials], np.float32)[self.face_material]
        self._face_emissive = self._emissive.astype(np.float32)[self.face_material]
        self._normals32 = self.face_normals.astype(np.float32)
        self._textured = [i for i, m in enumerate(scene.materials) if m.texture is not None]
        self._sky_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._exitant_cache: dict[int, np.ndarray] = {}
        self._gather = None

    # -- geometry -------------------------------------------------------------
    def _build_geometry(self):
        tris, mats, sts = [], [], []
        for m in self.scene.meshes:
            if len(m.faces) == 0:
                continue
            tris.append(m.vertices[m.faces])
            mats.append(m.material)
            sts.append(m.st if m.st is not None else np.zeros((len(m.faces), 3, 2), np.float32))
        if tris:
            tri, mat, st = np.concatenate(tris), np.concatenate(mats), np.concatenate(sts).astype(np.float64)
            tri, mat, st = _refine(tri, mat, st, self.spacing)
        else:
            tri, mat, st = np.zeros((0, 3, 3)), np.zeros(0, np.int32), np.zeros((0, 3, 2))
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area2 = np.linalg.norm(normal, axis=-1)
        keep = area2 > 1e-12 * self.scale**2
        tri, mat, st, normal, area2 = tri[keep], mat[keep], st[keep], normal[keep], area2[keep]
        self.face_normals = normal / area2[:, None] if len(tri) else normal
        self.face_material = mat.astype(np.int64)
        self.face_st = st
        # weld corners to vertices by quantised position
        q = np.round(tri.reshape(-1, 3) / (1e-6 * self.scale)).astype(np.int64)
        uniq, inverse = np.unique(q, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        self.vertices = np.zeros((len(uniq), 3))
        self.vertices[inverse] = tri.reshape(-1, 3)
        self.faces = inverse.reshape(-1, 3)
        # irradiance samples: distinct (vertex, normal bin); normal bin = nearest of 26 axis-ish directions
        bins = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)], float)
        bins = _normalize(bins)
        corner_bin = np.argmax(self.face_normals @ bins.T, axis=1).repeat(3)
        key = inverse * 26 + corner_bin
        skey, sidx = np.unique(key, return_inverse=True)
        sidx = sidx.reshape(-1)
        self.corner_sample = sidx.reshape(-1, 3)
        ns = len(skey)
        self.sample_pos = self.vertices[skey // 26] if ns else np.zeros((0, 3))
        acc = np.zeros((ns, 3))
        np.add.at(acc, sidx, np.repeat(self.face_normals * area2[:, None], 3, axis=0))
        self.sample_normal = _normalize(acc)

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
            st = self.face_st[prim[sel]]
            b = np.stack([1 - u[sel] - v[sel], u[sel], v[sel]], -1)
            uv = np.einsum("nk,nkc->nc", b, st)
            out[sel] = sample_texture(m.texture, uv, m.wrap) * m.texture_scale + m.texture_bias
        return out

    def _side(self, prim: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """0 where a ray of direction ``dirs`` sees the front (+normal) side of ``prim``, else 1."""
        return (np.einsum("nc,nc->n", self.face_normals[prim], dirs) > 0).astype(np.int64)

    def _dome(self, dirs: np.ndarray) -> np.ndarray:
        out = np.zeros((len(dirs), 3))
        for d in self.scene.domes:
            if len(dirs):
                out += d.radiance(dirs)
        return out

    # -- probe-independent lighting -------------------------------------------
    def _direct(self, pos: np.ndarray, nrm: np.ndarray, rng) -> np.ndarray:
        """Irradiance ``(N, 3)`` from distant and area lights at points with normals (shadowed)."""
        e = np.zeros((len(pos), 3))
        o = pos + nrm * self.eps
        for lt in self.scene.distant_lights:
            k = self.distant_samples if lt.angle > 1.0 else 1
            cos_max = np.cos(lt.half_angle)
            t, b = _onb(lt.to_light[None])
            for j in range(k):
                if k == 1:
                    w = lt.to_light
                else:
                    u1, u2 = (j + rng.random()) / k, rng.random()
                    ct = 1 - u1 * (1 - cos_max)
                    st_ = np.sqrt(max(0.0, 1 - ct * ct))
                    w = (t[0] * np.cos(2 * np.pi * u2) + b[0] * np.sin(2 * np.pi * u2)) * st_ + lt.to_light * ct
                cos = nrm @ w
                lit = np.nonzero(cos > 0)[0]
                vis = self.tracer.visible(o[lit], np.broadcast_to(w, (len(lit), 3)))
                e[lit[vis]] += np.outer(cos[lit[vis]], lt.illuminance) / k
        k = self.light_samples
        grid = (_hammersley(k) + rng.random(2)) % 1.0
        for lt in self.scene.sphere_lights:
            to_c = lt.center - pos
            d = np.linalg.norm(to_c, axis=-1)
            outside = d > lt.radius * (1 + 1e-6)
            w0 = to_c / np.maximum(d, 1e-300)[:, None]
            cos_a = np.sqrt(np.clip(1 - (lt.radius / np.maximum(d, 1e-300)) ** 2, 0, 1))
            omega = 2 * np.pi * (1 - cos_a)
            t, b = _onb(w0)
            for u1, u2 in grid:
                ct = 1 - u1 * (1 - cos_a)
                st_ = np.sqrt(np.clip(1 - ct * ct, 0, 1))
                phi = 2 * np.pi * u2
                w = (t * np.cos(phi)[..., None] + b * np.sin(phi)[..., None]) * st_[:, None] + w0 * ct[:, None]
                cos = np.einsum("nc,nc->n", nrm, w)
                # distance to the near side of the sphere along w
                proj = d * ct
                dist = proj - np.sqrt(np.maximum(lt.radius**2 - (d * d - proj * proj), 0))
                lit = np.nonzero((cos > 0) & outside)[0]
                vis = self.tracer.visible(o[lit], w[lit], dist[lit] * (1 - 1e-4))
                sel = lit[vis]
                e[sel] += (omega[sel] * cos[sel])[:, None] * lt.radiance / k
        for lt in self.scene.planar_lights:
            m = lt.local_to_world
            pts = lt.local_points(grid) @ m[:3, :2].T + m[:3, 3]
            n_emit, area = lt.emit_normal, lt.area
            for y in pts:
                to_l = y - pos
                dist = np.linalg.norm(to_l, axis=-1)
                w = to_l / np.maximum(dist, 1e-300)[:, None]
                cos = np.einsum("nc,nc->n", nrm, w)
                cos_l = -(w @ n_emit)
                lit = np.nonzero((cos > 0) & (cos_l > 0))[0]
                vis = self.tracer.visible(o[lit], w[lit], dist[lit] * (1 - 1e-4))
                sel = lit[vis]
                g = cos[sel] * cos_l[sel] / np.maximum(dist[sel] ** 2, (1e-3 * self.scale) ** 2)
                e[sel] += (g * area / k)[:, None] * lt.radiance
        return e

    def _split_dome(self):
        """The summed domes as a face-32 cube with its peaks removed, and the peaks.

        Texels brighter than ``T = max(4 mean, the 33rd largest luminance)`` keep
        radiance ``T`` in the residual cube; the excess ``(L - T) Omega`` of each
        becomes a directional light at the texel centre, sampled with one shadow
        ray per irradiance sample.  So a sun in an HDRI is lit exactly (and
        shadowed) instead of being found by a few gather rays.  Power is
        conserved; the residual is what the gather rays see.
        Returns ``(Environment | None, [(direction (3,), E_n (3,)), ...])``.
        """
        if not self.scene.domes:
            return None, []
        from .environment import Environment

        f, k = 32, 4
        dirs = cubemap.texel_directions(f * k).reshape(-1, 3)
        omega_fine = cubemap.texel_solid_angles(f * k).reshape(-1, 1)
        rad = np.zeros((len(dirs), 3))
        for d in self.scene.domes:
            lod = max(0.0, 0.5 * np.log2(d.environment.texel_count / len(dirs)))
            rad += d.radiance(dirs, lod)
        cube = ((rad * omega_fine).reshape(6, f, k, f, k, 3).sum((2, 4))
                / omega_fine.reshape(6, f, k, f, k, 1).sum((2, 4)))
        omega = cubemap.texel_solid_angles(f)
        lum = cube @ np.array([0.2126, 0.7152, 0.0722])
        mean = float((lum * omega).sum() / omega.sum())
        thresh = max(4.0 * mean, float(np.sort(lum.ravel())[-_DOME_PEAKS - 1]))
        peaks = []
        if thresh > 0:
            over = np.argwhere(lum > thresh)
            centres = cubemap.texel_directions(f)
            for fi, r, c in over:
                excess = cube[fi, r, c] * (1.0 - thresh / lum[fi, r, c])
                cube[fi, r, c] -= excess
                peaks.append((centres[fi, r, c], excess * omega[fi, r, c]))
        return Environment.from_cube(np.maximum(cube, 0.0).astype(np.float32)), peaks

    def _build_gather(self):
        """Trace the gather rays once: direct irradiance, dome irradiance and the bounce operator."""
        ns = len(self.sample_pos)
        rng = np.random.default_rng(self.seed)
        n = self.gather_samples
        pos = np.concatenate([self.sample_pos, self.sample_pos])
        nrm = np.concatenate([self.sample_normal, -self.sample_normal])  # row s: front, ns + s: back
        e_direct = self._direct(pos, nrm, rng)
        residual, peaks = self._split_dome()
        o = pos + nrm * self.eps
        for w_peak, e_peak in peaks:  # the dome's brightest texels: shadow rays, like distant lights
            cos = nrm @ w_peak
            lit = np.nonzero(cos > 0)[0]
            vis = lit[self.tracer.visible(o[lit], np.broadcast_to(w_peak, (len(lit), 3)))]
            e_direct[vis] += np.outer(cos[vis], e_peak)
        rows, cols, weights, emitted = [], [], [], np.zeros((2 * ns, 3))
        base = _hammersley(n)
        t, b = _onb(nrm)
        chunk = max(1, 400_000 // n)
        for s0 in range(0, 2 * ns, chunk):
            sl = slice(s0, min(2 * ns, s0 + chunk))
            m = sl.stop - sl.start
            u = (base[None] + rng.random((m, 1, 2))) % 1.0
            r, phi = np.sqrt(u[..., 0]), 2 * np.pi * u[..., 1]
            lz = np.sqrt(np.maximum(0.0, 1 - u[..., 0]))
            w = (t[sl, None] * (r * np.cos(phi))[..., None] + b[sl, None] * (r * np.sin(phi))[..., None]
                 + nrm[sl, None] * lz[..., None]).reshape(-1, 3)
            o = np.repeat(pos[sl] + nrm[sl] * self.eps, n, axis=0)
            prim, _, hu, hv = self.tracer.intersect(o, w)
            row = np.repeat(np.arange(sl.start, sl.stop), n)
            miss = prim < 0
            if miss.any() and residual is not None:
                np.add.at(e_direct, row[miss], residual.lookup(w[miss]) * (np.pi / n))
            hit = ~miss
            hp, hr, hw = prim[hit], row[hit], w[hit]
            hu, hv = hu[hit], hv[hit]
            np.add.at(emitted, hr, self._emissive[self.face_material[hp]] * (np.pi / n))
            rho = self._albedo(hp, hu, hv)  # (H, 3)
            side = self._side(hp, hw)
            bary = np.stack([1 - hu - hv, hu, hv], -1)
            for k in range(3):
                rows.append(hr)
                cols.append(self.corner_sample[hp, k] + side * ns)
                weights.append(rho * (bary[:, k] / n)[:, None])
        self._gather = (
            e_direct,
            emitted,
            np.concatenate(rows) if rows else np.zeros(0, np.int64),
            np.concatenate(cols) if cols else np.zeros(0, np.int64),
            np.concatenate(weights) if weights else np.zeros((0, 3)),
        )

    def irradiance(self, bounces: int = 1) -> np.ndarray:
        """Irradiance ``(2, S, 3)`` at every sample (front, back) after ``bounces`` interreflections."""
        bounces = int(bounces)
        if bounces < 0:
            raise ValueError(f"bounces must be >= 0, got {bounces}")
        if bounces not in self._exitant_cache:
            if self._gather is None:
                self._build_gather()
            e_direct, emitted, rows, cols, w = self._gather
            e = e_direct.copy()
            ns2 = len(e)
            for _ in range(bounces):
                e = e_direct + emitted + np.stack(
                    [np.bincount(rows, weights=w[:, c] * e[cols, c], minlength=ns2) for c in range(3)], -1
                )
            self._exitant_cache[bounces] = e.reshape(2, -1, 3)
        return self._exitant_cache[bounces]

    def set_irradiance(self, bounces: int, irradiance: np.ndarray) -> None:
        """Install a lighting solve computed elsewhere (e.g. another process's :meth:`irradiance`).

        ``irradiance`` ``(2, S, 3)`` must come from a renderer of the same scene
        and construction parameters (the sample layout is deterministic).
        """
        e = np.asarray(irradiance, np.float64)
        if e.shape != (2, len(self.sample_pos), 3):
            raise ValueError(f"irradiance must be (2, {len(self.sample_pos)}, 3) for this scene, got {e.shape}")
        self._exitant_cache[int(bounces)] = e
        self._exitant_cache.pop(("flat", int(bounces)), None)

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
        prim, t, u, v = self.tracer.intersect(np.asarray(origin, np.float64), dirs)
        hit = np.nonzero(prim >= 0)[0]
        miss = np.nonzero(prim < 0)[0]
        out = np.zeros((len(dirs), 3), np.float32)
        if len(miss) and (sky is not None or self.scene.domes):
            out[miss] = sky[miss] if sky is not None else self._dome(dirs[miss])
        if len(hit):
            hp, hu, hv = prim[hit], u[hit].astype(np.float32), v[hit].astype(np.float32)
            side = np.einsum("nc,nc->n", self._normals32[hp], dirs[hit].astype(np.float32)) > 0
            cs = self.corner_sample[hp] + (side * len(self.sample_pos))[:, None]
            bary = np.stack([1 - hu - hv, hu, hv], -1)
            eh = np.einsum("nk,nkc->nc", bary, e[cs])
            out[hit] = self._face_emissive[hp] + self._albedo(hp, hu, hv) * (eh * np.float32(1 / np.pi))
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
        cube = rad.reshape(6, f, f, k * k, 3).mean(axis=3)
        self._splat_small_lights(p, cube, f, k)
        return cube.astype(np.float32)


    def _sky(self, f: int, k: int, jitter: bool, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Primary ray directions ``(N, 3)`` float32 and the probe-independent radiance of
        those rays if they escape ``(N, 3)``: domes plus distant-light discs large enough to resolve."""
        key = (f, k, jitter, seed)
        if key not in self._sky_cache:
            dirs = _ray_directions(f, k, jitter, seed).reshape(-1, 3)
            sky = self._dome(dirs)
            thresh = _RESOLVE_SUBSAMPLES * self._sub_omega(f, k)
            for lt in self.scene.distant_lights:
                if 2 * np.pi * (1 - np.cos(lt.half_angle)) >= thresh:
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
        omega_texel = cubemap.texel_solid_angles(f)[0]
        items = []  # (direction, power (3,), distance or None)
        for lt in self.scene.distant_lights:
            omega = 2 * np.pi * (1 - np.cos(lt.half_angle))
            if omega < thresh:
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

    # -- probe placement helpers ----------------------------------------------
    def inside_geometry(self, points) -> np.ndarray:
        """True for points ``(N, 3)`` inside closed geometry: majority of three ray-parity tests."""
        pts = np.atleast_2d(np.asarray(points, np.float64))
        axes = _normalize(np.array([[0.5377, 0.8324, 0.1338], [-0.7071, 0.1, 0.6999], [0.1, -0.6, -0.79]]))
        votes = np.zeros(len(pts), np.int64)
        for a in axes:
            votes += self._crossings(pts, a) % 2
        return votes >= 2

    def _crossings(self, pts, axis) -> np.ndarray:
        count = np.zeros(len(pts), np.int64)
        o = pts.copy()
        live = np.arange(len(pts))
        d = np.broadcast_to(axis, (len(pts), 3))
        for _ in range(256):
            if len(live) == 0:
                break
            prim, t, _, _ = self.tracer.intersect(o[live], d[: len(live)])
            hit = prim >= 0
            count[live[hit]] += 1
            o[live[hit]] += axis * (t[hit] + self.eps)[:, None]
            live = live[hit]
        return count

    def distance_to_geometry(self, points) -> np.ndarray:
        """Exact distance ``(N,)`` from points ``(N, 3)`` to the nearest triangle (inf if none).

        Candidates come from a k-d tree over triangle centroids (scipy): the
        nearest centroid bounds the distance from above by ``dn``, and a
        triangle within ``dn`` has its centroid within ``dn`` plus its
        centroid-to-corner radius.  Triangles are split at four times the
        median radius: the few large ones (a ground plane) are tested for
        every point, the small ones only within ``dn + 2 r_small`` (so one big
        triangle does not make every triangle a candidate).
        """
        from scipy.spatial import cKDTree

        pts = np.atleast_2d(np.asarray(points, np.float64))
        if len(self.faces) == 0:
            return np.full(len(pts), np.inf)
        tri = self.vertices[self.faces]
        cen = tri.mean(axis=1)
        radii = np.linalg.norm(tri - cen[:, None], axis=-1).max(axis=1)
        large = radii > 4.0 * np.median(radii)
        small = np.flatnonzero(~large)
        r_small = radii[small].max() if small.size else 0.0
        if getattr(self, "_kdtree", None) is None:
            self._kdtree = (cKDTree(cen), cKDTree(cen[small]) if small.size else None)
        tree, small_tree = self._kdtree
        dn, _ = tree.query(pts)
        big = tri[large]
        out = np.empty(len(pts))
        near = small_tree.query_ball_point(pts, dn + 2 * r_small) if small_tree is not None else [[]] * len(pts)
        for i, cand in enumerate(near):
            cands = tri[small[np.asarray(cand, np.int64)]]
            if len(big):
                cands = np.concatenate([cands, big]) if len(cands) else big
            out[i] = np.sqrt(_point_triangle_sq(pts[i], cands).min())
        return out


def _planar_solid_angle(lt, p: np.ndarray) -> tuple[float, np.ndarray]:
    """Small-light solid angle ``A cos / d^2`` of a planar light seen from ``p``, and its centre."""
    c = lt.local_to_world[:3, 3]
    to_c = c - p
    d2 = max(float(to_c @ to_c), 1e-30)
    return lt.area * abs(float(to_c @ lt.emit_normal)) / d2**1.5, c


def _point_triangle_sq(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Squared distances ``(T,)`` from point ``(3,)`` to triangles ``(T, 3, 3)`` (Ericson, RTCD 5.1.5)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in, w_in = vb / denom, vc / denom
        q = a + ab * v_in[:, None] + ac * w_in[:, None]
        v_ab = d1 / (d1 - d3)
        w_ac = d2 / (d2 - d6)
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    conds = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (d6 >= 0) & (d5 <= d6),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
    ]
    choices = [a, b, c, a + ab * v_ab[:, None], a + ac * w_ac[:, None], b + (c - b) * w_bc[:, None]]
    for cond, ch in zip(reversed(conds), reversed(choices)):
        q = np.where(cond[:, None], ch, q)
    return np.einsum("ij,ij->i", p - q, p - q)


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
    out = _normalize(dirs)
    out.setflags(write=False)
    return out
