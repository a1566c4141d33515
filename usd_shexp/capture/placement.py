"""Where a light probe may sit: inside / too-close queries and relocation (shared by bake and validate).

Inside test (the DDGI probe-relocation rule, Majercik et al. 2021)
------------------------------------------------------------------
From a point ``p`` cast ``RAYS`` (96) directions of a spherical Fibonacci
lattice (:func:`usd_shexp.capture.tracer.fibonacci_sphere`) and look at each first
hit: it is a *back face* when the ray meets the triangle from behind
(``n . d > 0``, ``n`` the right-handed face normal) and the prim is not
``doubleSided`` (a double-sided prim is front-facing from both sides).
``p`` is inside geometry when

    back-face share = (rays whose first hit is a back face) / RAYS  >  THRESHOLD (0.25).

A point in a closed room of single-sided walls facing inward sees only front
faces (share 0); a point inside a closed solid sees only back faces (share
1); a point in a wall of one-sided planes sees the backs of the planes it is
behind.  (Ray-crossing parity, the earlier test, calls every point of a
closed room "inside".)

Relocation
----------
A probe that is inside, or closer than ``clearance`` to a surface, is moved
to the nearest free position within ``max_shift``: candidates on shells of
radius ``max_shift k / 8`` (k = 1..8) in 26 directions (the cube's faces,
edges and corners), plus, for an inside point, the exits just past each
back face it sees (``p + d (t + clearance)``).  A candidate is free when it
is not inside and at least ``clearance`` from every triangle; a probe that
starts outside geometry may not move through a surface (the segment must be
unoccluded), so it never jumps into the next room.  The nearest free
candidate wins (ties: the first in a fixed order), so the result is
deterministic.  A probe with no free candidate keeps its reason.

Distance: exact point-triangle distance (Ericson, RTCD 5.1.5) over the
candidates a k-d tree of triangle centroids leaves (see :meth:`Placement.distance`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usd_shexp.capture.tracer import Tracer, fibonacci_sphere, normalize

#: rays per inside test
RAYS = 96
#: a point is inside when more than this share of its rays first hit a back face
THRESHOLD = 0.25
#: candidate shells per relocation, between max_shift / SHELLS and max_shift
SHELLS = 8
#: reasons a point is not kept (also the keys of drop counts in reports)
INSIDE, TOO_CLOSE = "inside geometry", "too close to geometry"
_DIRS26 = normalize(np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                              if (i, j, k) != (0, 0, 0)], np.float64))


@dataclass
class Relocation:
    """Outcome of :meth:`Placement.relocate` for ``N`` points.

    ``points`` ``(N, 3)``: the position to use (moved or as given);
    ``moved`` ``(N,)`` bool; ``reason`` ``(N,)`` object: None where the point
    is usable, else :data:`INSIDE` or :data:`TOO_CLOSE`.
    """

    points: np.ndarray
    moved: np.ndarray
    reason: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return np.array([r is None for r in self.reason], bool)


class Placement:
    """Placement queries over one scene's triangles.

    ``tracer``: an Embree :class:`~usd_shexp.capture.tracer.Tracer` over the
    triangles ``vertices[faces]``; ``face_normals`` ``(F, 3)`` unit
    right-handed normals; ``double_sided`` ``(F,)`` bool; ``scale``: the
    scene's size (bounding-box diagonal), for ray offsets.
    """

    def __init__(self, tracer: Tracer, vertices, faces, face_normals, double_sided, scale: float):
        self.tracer = tracer
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.face_normals = np.asarray(face_normals, np.float64)
        self.double_sided = np.asarray(double_sided, bool)
        self.scale = float(scale) if scale > 0 else 1.0
        self.eps = 1e-6 * self.scale
        self.rays = fibonacci_sphere(RAYS)
        self._kdtree = None

    @classmethod
    def from_scene(cls, scene) -> "Placement":
        """From a :class:`~usd_shexp.capture.scene.Scene`'s meshes as they are (no refinement)."""
        verts, faces, double, base = [], [], [], 0
        for m in scene.meshes:
            if len(m.faces):
                verts.append(m.vertices)
                faces.append(m.faces + base)
                double.append(np.full(len(m.faces), bool(getattr(m, "double_sided", False))))
                base += len(m.vertices)
        v = np.concatenate(verts) if verts else np.zeros((0, 3))
        f = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        d = np.concatenate(double) if double else np.zeros(0, bool)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]) if len(f) else np.zeros((0, 3))
        lo, hi = scene.bounds()
        return cls(Tracer(v, f), v, f, normalize(n), d, float(np.linalg.norm(hi - lo)))

    # -- queries ---------------------------------------------------------------
    def _cast(self, points: np.ndarray):
        """First hits of the ray set from every point: ``(back (N, R) bool, t (N, R))``."""
        pts = np.atleast_2d(np.asarray(points, np.float64))
        n, r = len(pts), len(self.rays)
        dirs = np.tile(self.rays, (n, 1))
        prim, t, _, _ = self.tracer.intersect(np.repeat(pts, r, axis=0), dirs)
        hit = prim >= 0
        back = np.zeros(n * r, bool)
        hp = prim[hit]
        back[hit] = (np.einsum("nc,nc->n", self.face_normals[hp], dirs[hit]) > 0) & ~self.double_sided[hp]
        return back.reshape(n, r), t.reshape(n, r)

    def backface_share(self, points) -> np.ndarray:
        """Share ``(N,)`` of :data:`RAYS` rays from each point whose first hit is a back face."""
        pts = np.atleast_2d(np.asarray(points, np.float64))
        if len(pts) == 0:
            return np.zeros(0)
        return self._cast(pts)[0].mean(axis=1)

    def inside(self, points) -> np.ndarray:
        """True ``(N,)`` where the back-face share exceeds :data:`THRESHOLD` (module doc)."""
        return self.backface_share(points) > THRESHOLD

    def distance(self, points) -> np.ndarray:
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
        if self._kdtree is None:
            cen = tri.mean(axis=1)
            radii = np.linalg.norm(tri - cen[:, None], axis=-1).max(axis=1)
            large = radii > 4.0 * np.median(radii)
            small = np.flatnonzero(~large)
            r_small = radii[small].max() if small.size else 0.0
            self._kdtree = (cKDTree(cen), cKDTree(cen[small]) if small.size else None, small, large, r_small)
        tree, small_tree, small, large, r_small = self._kdtree
        dn, _ = tree.query(pts)
        big = tri[large]
        out = np.empty(len(pts))
        near = small_tree.query_ball_point(pts, dn + 2 * r_small) if small_tree is not None else [[]] * len(pts)
        for i, cand in enumerate(near):
            cands = tri[small[np.asarray(cand, np.int64)]]
            if len(big):
                cands = np.concatenate([cands, big]) if len(cands) else big
            out[i] = np.sqrt(point_triangle_sq(pts[i], cands).min())
        return out

    # -- relocation ------------------------------------------------------------
    def relocate(self, points, clearance: float, max_shift: float) -> Relocation:
        """Keep, move (at most ``max_shift``) or reject each point (module doc)."""
        pts = np.atleast_2d(np.asarray(points, np.float64)).copy()
        n = len(pts)
        reason = np.full(n, None, object)
        moved = np.zeros(n, bool)
        if n == 0 or len(self.faces) == 0:
            return Relocation(pts, moved, reason)
        back, t = self._cast(pts)
        inside = back.mean(axis=1) > THRESHOLD
        dist = np.full(n, np.inf)
        if clearance > 0:
            dist[~inside] = self.distance(pts[~inside])
        reason[inside] = INSIDE
        reason[~inside & (dist < clearance)] = TOO_CLOSE
        todo = [i for i in range(n) if reason[i] is not None]
        if not todo or max_shift <= 0:
            return Relocation(pts, moved, reason)
        margin = max(clearance, 1e-3 * self.scale)
        for i in todo:
            cands = [pts[i] + _DIRS26 * (max_shift * k / SHELLS) for k in range(1, SHELLS + 1)]
            if inside[i]:  # just past each back face the point sees
                exit_t = t[i] + margin
                sel = back[i] & (exit_t <= max_shift)
                cands.append(pts[i] + self.rays[sel] * exit_t[sel, None])
            cands = np.concatenate(cands)
            shift = np.linalg.norm(cands - pts[i], axis=1)
            order = np.argsort(shift, kind="stable")
            cands, shift = cands[order], shift[order]
            found = self._first_free(pts[i], cands, shift, clearance, through_walls=bool(inside[i]))
            if found is not None:
                pts[i], moved[i], reason[i] = found, True, None
        return Relocation(pts, moved, reason)

    def _first_free(self, origin, cands, shift, clearance, through_walls: bool):
        """The first free candidate (in the given order), or None; tested in blocks of 26."""
        for s in range(0, len(cands), 26):
            c = cands[s : s + 26]
            ok = ~self.inside(c)
            if not through_walls and ok.any():
                d = c[ok] - origin
                length = np.linalg.norm(d, axis=1)
                vis = self.tracer.visible(origin[None], d / length[:, None], length + clearance)
                ok[np.flatnonzero(ok)[~vis]] = False
            if clearance > 0 and ok.any():
                idx = np.flatnonzero(ok)
                ok[idx[self.distance(c[idx]) < clearance]] = False
            if ok.any():
                return c[np.flatnonzero(ok)[0]]
        return None


def point_triangle_sq(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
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


__all__ = ["Placement", "Relocation", "RAYS", "THRESHOLD", "INSIDE", "TOO_CLOSE", "point_triangle_sq"]
