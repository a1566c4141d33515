"""The probe-independent lighting solve of :class:`usd_shexp.capture.raycast.CaptureRenderer`.

Irradiance samples (bounded by the scene's size in space, not its vertex count)
------------------------------------------------------------------------------
The meshes are split until no edge is longer than ``spacing`` (refinement
stops short of :data:`MAX_REFINED_TRIANGLES`), the corners are welded, and
each corner is assigned to a sample: the *cell* of a regular grid of pitch
``spacing / 2`` that holds it, paired with its face normal's bin (the
nearest of 26 axis and diagonal directions).  A sample sits at the member
corner nearest the cluster's mean (a point on the surface) with the
area-weighted mean normal of its members.  On a coarse mesh (corners
``spacing / 2`` or more apart) this is one sample per (vertex, normal); on
a dense one (a 400k-face scan) many corners share a sample, so the sample
count grows with surface area over ``spacing^2``, and never exceeds
:data:`MAX_SAMPLES` (the pitch grows by 1.5x until it fits).  Each sample
stores ``E`` for both sides; a ray hit blends its triangle's three corner
samples barycentrically.

Lighting (per sample and side; the formulas are in :mod:`usd_shexp.capture.raycast`)
--------------------------------------------------------------------------
``E_direct`` (distant, sphere, rect and disk lights with shadow rays, the
dome's peaks split off as directional lights, the dome's residual through
the gather rays) and the bounce operator: ``gather_samples`` cosine rays per
sample and side; a hit at ``y`` contributes ``rho(y) / N * E(y)`` through
*one* corner sample of the hit triangle, chosen with probability equal to
its barycentric weight (an unbiased estimate of the barycentric blend with
a third of the storage).  Duplicate (row, column) entries of a chunk of rows
are summed as they are traced, and the operator is kept in compact types
(int32 indices, float32 RGB weights), so its size is bounded by
``2 S N`` entries of 20 bytes, ``S <= MAX_SAMPLES``.
"""

from __future__ import annotations

import numpy as np

from usd_shexp.envmap import cubemap
from usd_shexp.envmap.environment import Environment
from usd_shexp.model.sampling import hammersley, tangent_frames
from usd_shexp.capture.tracer import normalize

#: refinement for the irradiance samples stops before the mesh would exceed this many triangles
MAX_REFINED_TRIANGLES = 400_000
#: at most this many (position cell, normal bin) samples; the cell grows until the scene fits
MAX_SAMPLES = 100_000
#: sample cell pitch as a fraction of the lighting spacing
SAMPLE_CELL = 0.5
#: at most this many of the dome's brightest texels are lit with shadow rays (see split_dome)
DOME_PEAKS = 32
#: gather rays traced per batch
GATHER_BATCH = 400_000

_BINS = normalize(np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                            if (i, j, k) != (0, 0, 0)], float))


def refine(tri, st, per_face, spacing, max_triangles=MAX_REFINED_TRIANGLES):
    """Midpoint-split triangles ``(F, 3, 3)`` with an edge longer than ``spacing``.

    Face-varying ``st`` ``(F, 3, 2)`` and the per-face arrays of ``per_face``
    (a list of ``(F,)`` arrays) follow; at most 12 rounds, and no round that
    would exceed ``max_triangles``.  Returns ``(tri, st, per_face)``.
    """
    per_face = list(per_face)
    for _ in range(12):
        edges = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=-1).max(axis=1)
        big = edges > spacing
        if not big.any() or len(tri) + 3 * int(big.sum()) > max_triangles:
            break
        new = []
        for a in (tri[big], st[big]):
            m = (a + np.roll(a, -1, axis=1)) / 2  # midpoints of edges 01, 12, 20
            m01, m12, m20 = m[:, 0], m[:, 1], m[:, 2]
            new.append(np.concatenate([
                np.stack([a[:, 0], m01, m20], 1),
                np.stack([m01, a[:, 1], m12], 1),
                np.stack([m20, m12, a[:, 2]], 1),
                np.stack([m01, m12, m20], 1),
            ]))
        tri = np.concatenate([tri[~big], new[0]])
        st = np.concatenate([st[~big], new[1]])
        per_face = [np.concatenate([a[~big], np.tile(a[big], 4)]) for a in per_face]
    return tri, st, per_face


def cluster_samples(corners, corner_normal, corner_area, cell):
    """Assign corners ``(C, 3)`` to (cell, normal bin) samples (module doc).

    ``corner_normal`` ``(C, 3)`` unit face normals, ``corner_area`` ``(C,)``
    weights.  Returns ``(corner_sample (C,) int32, sample_pos (S, 3),
    sample_normal (S, 3))``; the cell grows by 1.5x until ``S <= MAX_SAMPLES``.
    """
    if len(corners) == 0:
        return np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros((0, 3))
    corner_bin = np.argmax(corner_normal @ _BINS.T, axis=1)
    lo = corners.min(axis=0)
    while True:
        q = np.floor((corners - lo) / cell).astype(np.int64)
        dims = q.max(axis=0) + 1
        key = ((q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]) * 26 + corner_bin
        _, sidx = np.unique(key, return_inverse=True)
        sidx = sidx.reshape(-1)
        ns = int(sidx.max()) + 1
        if ns <= MAX_SAMPLES:
            break
        cell *= 1.5
    count = np.bincount(sidx, minlength=ns).astype(np.float64)
    mean = np.stack([np.bincount(sidx, corners[:, c], ns) for c in range(3)], -1) / count[:, None]
    gap = np.linalg.norm(corners - mean[sidx], axis=1)
    order = np.lexsort((gap, sidx))  # per sample, its nearest member first
    first = order[np.r_[0, np.flatnonzero(np.diff(sidx[order])) + 1]]
    pos = np.zeros((ns, 3))
    pos[sidx[first]] = corners[first]
    acc = np.stack([np.bincount(sidx, corner_normal[:, c] * corner_area, ns) for c in range(3)], -1)
    return sidx.astype(np.int32), pos, normalize(acc)


class LightingSolve:
    """Mixin of :class:`usd_shexp.capture.raycast.CaptureRenderer`: geometry, samples and the lighting solve.

    The host provides ``scene``, ``spacing``, ``scale``, ``eps``, ``tracer``
    (after :meth:`_build_geometry`), ``_albedo``, ``_side``, ``_emissive``
    and the sample counts.
    """

    def _build_geometry(self):
        """World triangles (refined, welded), per-face data and the irradiance samples."""
        tris, mats, sts, dbl = [], [], [], []
        for m in self.scene.meshes:
            if len(m.faces) == 0:
                continue
            tris.append(m.vertices[m.faces])
            mats.append(m.material)
            sts.append(m.st if m.st is not None else np.zeros((len(m.faces), 3, 2), np.float32))
            dbl.append(np.full(len(m.faces), bool(getattr(m, "double_sided", False))))
        if tris:
            tri, st = np.concatenate(tris), np.concatenate(sts).astype(np.float64)
            tri, st, (mat, dbl) = refine(tri, st, [np.concatenate(mats), np.concatenate(dbl)], self.spacing)
        else:
            tri, st, mat, dbl = np.zeros((0, 3, 3)), np.zeros((0, 3, 2)), np.zeros(0, np.int32), np.zeros(0, bool)
        del tris, sts
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area2 = np.linalg.norm(normal, axis=-1)
        keep = area2 > 1e-12 * self.scale**2
        tri, mat, st, normal, area2, dbl = tri[keep], mat[keep], st[keep], normal[keep], area2[keep], dbl[keep]
        self.face_normals = normal / area2[:, None] if len(tri) else normal
        self.face_material = mat.astype(np.int32)
        self.face_double_sided = dbl.astype(bool)
        self.face_st = st.astype(np.float32)
        # weld corners to vertices by quantised position
        q = np.round(tri.reshape(-1, 3) / (1e-6 * self.scale)).astype(np.int64)
        uniq, inverse = np.unique(q, axis=0, return_inverse=True)
        del q
        inverse = inverse.reshape(-1)
        self.vertices = np.zeros((len(uniq), 3))
        self.vertices[inverse] = tri.reshape(-1, 3)
        self.faces = inverse.reshape(-1, 3).astype(np.int32)
        corner_sample, self.sample_pos, self.sample_normal = cluster_samples(
            tri.reshape(-1, 3), np.repeat(self.face_normals, 3, axis=0), np.repeat(area2, 3), SAMPLE_CELL * self.spacing)
        self.corner_sample = corner_sample.reshape(-1, 3)

    def _direct(self, pos: np.ndarray, nrm: np.ndarray, rng) -> np.ndarray:
        """Irradiance ``(N, 3)`` from distant and area lights at points with normals (shadowed)."""
        e = np.zeros((len(pos), 3))
        o = pos + nrm * self.eps
        for lt in self.scene.distant_lights:
            k = self.distant_samples if lt.angle > 1.0 else 1
            cos_max = np.cos(lt.half_angle)
            t, b = tangent_frames(lt.to_light[None])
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
        grid = (hammersley(k, centred=True) + rng.random(2)) % 1.0
        for lt in self.scene.sphere_lights:
            to_c = lt.center - pos
            d = np.linalg.norm(to_c, axis=-1)
            outside = d > lt.radius * (1 + 1e-6)
            w0 = to_c / np.maximum(d, 1e-300)[:, None]
            cos_a = np.sqrt(np.clip(1 - (lt.radius / np.maximum(d, 1e-300)) ** 2, 0, 1))
            omega = 2 * np.pi * (1 - cos_a)
            t, b = tangent_frames(w0)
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
        thresh = max(4.0 * mean, float(np.sort(lum.ravel())[-DOME_PEAKS - 1]))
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
        """Trace the gather rays once: direct irradiance, dome irradiance and the bounce operator (module doc)."""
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
        base = hammersley(n, centred=True)
        t, b = tangent_frames(nrm)
        chunk = max(1, GATHER_BATCH // n)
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
            pick = rng.random(len(prim))  # which corner carries each hit (probability = barycentric weight)
            row = np.repeat(np.arange(sl.start, sl.stop), n)
            miss = prim < 0
            if miss.any() and residual is not None:
                np.add.at(e_direct, row[miss], residual.lookup(w[miss]) * (np.pi / n))
            hit = ~miss
            hp, hr, hw = prim[hit], row[hit], w[hit]
            hu, hv, pick = hu[hit], hv[hit], pick[hit]
            np.add.at(emitted, hr, self._emissive[self.face_material[hp]] * (np.pi / n))
            rho = self._albedo(hp, hu, hv) * np.float32(1.0 / n)  # (H, 3)
            corner = np.where(pick < 1 - hu - hv, 0, np.where(pick < 1 - hv, 1, 2))
            col = self.corner_sample[hp, corner].astype(np.int64) + self._side(hp, hw) * ns
            key, inv = np.unique(hr * (2 * ns) + col, return_inverse=True)  # sum duplicates as we go
            inv = inv.reshape(-1)
            rows.append((key // (2 * ns)).astype(np.int32))
            cols.append((key % (2 * ns)).astype(np.int32))
            weights.append(np.stack([np.bincount(inv, rho[:, c], len(key)) for c in range(3)], -1).astype(np.float32))
            del prim, hu, hv, w, o, row, hp, hr, hw, rho, col, key, inv
        self._gather = (
            e_direct,
            emitted,
            np.concatenate(rows) if rows else np.zeros(0, np.int32),
            np.concatenate(cols) if cols else np.zeros(0, np.int32),
            np.concatenate(weights) if weights else np.zeros((0, 3), np.float32),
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


__all__ = ["LightingSolve", "refine", "cluster_samples", "MAX_SAMPLES", "MAX_REFINED_TRIANGLES"]
