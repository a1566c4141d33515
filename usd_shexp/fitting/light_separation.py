"""Light separation: the strongest peak of a capture (a sun) handed to the renderer as an analytic light.

A probe stores what it cannot draw sharply; a sun is better drawn by the
renderer as a light (shadowed, exact for any roughness).  This module splits
a capture into a *residual* environment, fitted or prefiltered as usual, and
a :class:`SeparatedLight`, a uniform disc that the renderer draws through
the same GGX BRDF (:mod:`usd_shexp.model.disc_light`).

Peak finding (:func:`separate_peak`), on texel luminance
``Y_t = 0.2126 R + 0.7152 G + 0.0722 B`` and solid angles ``w_t`` (exact, sum
4 pi) of the capture's own layout (lat-long or cube):

* ``Y_mean = sum_t Y_t w_t / 4 pi``; candidates: texels with
  ``Y_t > T = threshold * Y_mean`` (default ``threshold`` 20).  None: no
  light, the capture comes back unchanged (an overcast sky, a studio
  without a clear peak).
* The peak's centre: the candidate with the largest excess power
  ``sum (Y_s - T) w_s`` over the candidates ``s`` within ``smooth`` degrees
  of it (a smoothed brightest texel: one hot pixel does not outweigh a sun;
  the :data:`MAX_CENTRES` brightest candidates are tried, the sum runs over
  the :data:`MAX_SMOOTHED` of largest excess, which bounds the work for
  large textures; the pairs within ``smooth`` come from the grid's neighbour
  table, built once per layout and shape and shared by every capture, or,
  for grids too fine for a table, from k-d trees per capture).
* The light: every candidate within ``radius`` degrees (default 12) of the
  centre is clamped to luminance ``T`` keeping its colour ratios,
  ``L'_t = L_t T / Y_t``; the light is the excess ``X_t = L_t - L'_t``,
  computed in float64 from the float32 texels, so ``L'_t + X_t == L_t``
  exactly (in float64) and power is conserved.

The disc (``SeparatedLight``) of that excess, with weights
``u_t = Y(X_t) w_t``:

* direction ``d = normalize(sum_t u_t l_t)`` (``l_t``: texel centre);
* power ``P = sum_t X_t w_t`` (RGB, radiance x sr: the integral of L dw);
* angular spread matched by the mean cosine to ``d``: a uniform disc of
  half-angle ``theta`` has ``<cos> = (1 + cos theta) / 2``; the excess has
  ``<cos> = sum_t u_t (d.l_t) (1 - w_t / 4 pi) / sum_t u_t`` (a texel taken
  as a cap of its own solid angle, whose mean cosine about ``d`` is
  ``(d.l_t) (1 - w_t / 4 pi)``), so ``cos theta = 2 <cos> - 1``;
* solid angle ``Omega = 2 pi (1 - cos theta)``, radiance ``L = P / Omega``,
  illuminance at normal incidence ``E_n = L pi sin^2 theta``.

A stage ``DistantLight`` (:func:`from_distant_light`) is the same disc:
``angle`` its diameter, ``L = E_n / sizeFactor`` (UsdLux, :mod:`usd_shexp.capture.scene`);
``angle = 0`` is a delta light (``Omega = 0``, ``P = E_n``).

What a renderer draws for such a light is :mod:`usd_shexp.model.disc_light`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from usd_shexp.envmap.environment import Environment, _directions
from usd_shexp.task_pool import one_blas_thread

#: Rec. 709 luminance weights.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
#: Default peak threshold (x the capture's mean luminance) and radius (degrees).
THRESHOLD, RADIUS = 20.0, 12.0
#: Radius (degrees) of the excess-power smoothing that finds the peak's centre.
SMOOTH = 3.0
#: At most this many of the brightest candidates are tried as the centre, and the
#: smoothing sums over at most this many candidates of the largest excess power.
MAX_CENTRES, MAX_SMOOTHED = 2048, 65536


@dataclass(eq=False)
class SeparatedLight:
    """A uniform disc of light at infinity (module doc).

    ``direction``: ``(3,)`` unit, toward the light; ``power``: ``(3,)`` RGB,
    ``integral L dw`` over the disc (radiance x sr; for a delta light the
    illuminance ``E_n``); ``angle``: angular diameter in degrees (0: a delta
    light); ``share``: the light's fraction of the capture's luminance power
    (None when not separated from a capture); ``kind``: ``"dome-peak"`` or
    ``"distant"``; ``source``: what it was separated from (prim path or file).
    """

    direction: np.ndarray
    power: np.ndarray
    angle: float
    share: float | None = None
    kind: str = "dome-peak"
    source: str | None = None

    def __post_init__(self):
        d = np.asarray(self.direction, np.float64).reshape(3)
        self.direction = d / np.linalg.norm(d)
        self.power = np.asarray(self.power, np.float64).reshape(3)
        self.angle = float(self.angle)

    @property
    def half_angle(self) -> float:
        """``theta`` in radians, in [0, pi]."""
        return float(np.clip(np.radians(self.angle) / 2.0, 0.0, np.pi))

    @property
    def solid_angle(self) -> float:
        """``Omega = 2 pi (1 - cos theta)`` in sr (0 for a delta light)."""
        return float(2.0 * np.pi * (1.0 - np.cos(self.half_angle)))

    @property
    def radiance(self) -> np.ndarray | None:
        """Disc radiance ``P / Omega`` ``(3,)``; None for a delta light."""
        omega = self.solid_angle
        return self.power / omega if omega > 0 else None

    @property
    def illuminance(self) -> np.ndarray:
        """``E_n = L pi sin^2 theta`` ``(3,)`` at normal incidence (``P`` for a delta light)."""
        if self.solid_angle <= 0:
            return self.power.copy()
        return self.radiance * np.pi * np.sin(min(self.half_angle, np.pi / 2)) ** 2

    def transformed(self, matrix) -> "SeparatedLight":
        """The light with its direction mapped by ``matrix`` ``(3, 3)`` (column convention) and renormalised."""
        d = np.asarray(matrix, np.float64).reshape(3, 3) @ self.direction
        return SeparatedLight(d, self.power, self.angle, self.share, self.kind, self.source)

    def scaled(self, rgb) -> "SeparatedLight":
        """The light with its power multiplied by ``rgb`` (a dome's emission)."""
        return SeparatedLight(self.direction, self.power * np.asarray(rgb, np.float64), self.angle, self.share,
                              self.kind, self.source)

    def to_record(self) -> dict:
        """JSON/USD-dictionary-safe description: kind, source, direction, angle (deg), solidAngle (sr),
        radiance (omitted for a delta light), power, illuminance, powerShare (when known)."""
        rec = {"kind": self.kind, "source": self.source or "", "direction": self.direction.tolist(),
               "angle": self.angle, "solidAngle": self.solid_angle, "power": self.power.tolist(),
               "illuminance": self.illuminance.tolist()}
        if self.radiance is not None:
            rec["radiance"] = self.radiance.tolist()
        if self.share is not None:
            rec["powerShare"] = float(self.share)
        return rec

    @classmethod
    def from_record(cls, rec: dict) -> "SeparatedLight":
        """Inverse of :meth:`to_record`."""
        share = rec.get("powerShare")
        return cls(np.asarray(rec["direction"], np.float64), np.asarray(rec["power"], np.float64),
                   float(rec["angle"]), None if share is None else float(share), str(rec.get("kind", "dome-peak")),
                   rec.get("source") or None)


def from_distant_light(light) -> SeparatedLight:
    """A :class:`usd_shexp.capture.scene.DistantLight` (``to_light``, ``illuminance`` E_n, ``angle``) as a disc.

    ``P = disc_radiance * Omega`` (``disc_radiance = E_n / sizeFactor``), or
    ``E_n`` for ``angle = 0``.
    """
    probe = SeparatedLight(light.to_light, np.zeros(3), light.angle, kind="distant", source=light.path)
    omega = probe.solid_angle
    power = light.disc_radiance * omega if omega > 0 else light.illuminance
    return SeparatedLight(light.to_light, power, light.angle, kind="distant", source=light.path)


def _luminance(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb, np.float64) @ LUMINANCE


def peak_excess(env: Environment, threshold: float = THRESHOLD, radius: float = RADIUS, smooth: float = SMOOTH):
    """The peak's texels and excess (module doc): ``(index (K,), excess (K, 3) float64)`` or None.

    ``index``: flat texel indices into ``env.radiance()``; ``excess``:
    ``L_t - L'_t`` with ``L'_t`` the clamped float32 texel.
    """
    if threshold <= 0 or radius <= 0:
        raise ValueError(f"threshold and radius must be positive, got {threshold}, {radius}")
    rad = env.radiance()
    omega = env.solid_angles()
    lum = _luminance(rad)
    mean = float(lum @ omega / omega.sum())
    if mean <= 0:
        return None
    return _clamp_peak(rad, lum, omega, env.texel_directions(), threshold * mean, radius, smooth)


def _pairs_within(a: np.ndarray, b: np.ndarray | None, smooth: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)`` of unit vectors ``a (A, 3)``, ``b (B, 3)`` with ``a_i . b_j >= cos(smooth)``;
    for ``b`` None, the pairs of ``a`` with itself, in both orders, without ``i == j``.

    From k-d trees within the chord ``2 sin(smooth / 2)`` (a little more, so that the dot-product
    test decides every pair): work grows with the pairs found, not with ``A x B`` (a texture with
    thousands of texels above the level).
    """
    from scipy.spatial import cKDTree

    chord = 2.0 * np.sin(np.radians(smooth) / 2.0) * (1.0 + 1e-9) + 1e-12
    tree = cKDTree(a)
    if b is None:  # i < j from the one tree (half the work of a tree against itself), then both orders
        half = tree.query_pairs(chord, output_type="ndarray")
        i, j = np.concatenate([half[:, 0], half[:, 1]]), np.concatenate([half[:, 1], half[:, 0]])
    else:
        pairs = tree.sparse_distance_matrix(cKDTree(b), chord, output_type="ndarray")
        i, j = pairs["i"], pairs["j"]
    inside = np.einsum("ij,ij->i", a[i], (a if b is None else b)[j]) >= np.cos(np.radians(smooth))
    return i[inside], j[inside]


#: Grids whose neighbour table (:func:`_grid_neighbours`) would hold more pairs than this search per capture.
MAX_GRID_PAIRS = 4_000_000


@lru_cache(maxsize=4)
def _grid_neighbours(layout: str, shape: tuple[int, ...], smooth: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The texel pairs within ``smooth`` degrees of a layout and shape, computed once: CSR ``(indptr (T+1,),
    indices)`` (both orders, no texel with itself; the pairs of :func:`_pairs_within`), or None when the
    grid is too fine for a table (about ``T^2 (1 - cos smooth) / 2`` pairs above :data:`MAX_GRID_PAIRS`).

    The table depends on the grid, not on the capture: every capture of a bake shares it, and a capture's
    candidate pairs are a selection from it (:func:`_candidate_pairs`) instead of a k-d tree search.
    """
    count = int(np.prod(shape))
    if count * count * (1.0 - np.cos(np.radians(smooth))) / 2.0 > MAX_GRID_PAIRS:
        return None
    dirs = _directions(layout, tuple(shape)).reshape(-1, 3)
    i, j = _pairs_within(dirs, None, smooth)
    order = np.lexsort((j, i))
    i, j = i[order], j[order]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(i, minlength=count))]).astype(np.int64)
    for a in (indptr, j):
        a.flags.writeable = False
    return indptr, j.astype(np.int32)


def _candidate_pairs(table: tuple[np.ndarray, np.ndarray], cand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pairs ``(i, j)`` of :func:`_pairs_within` among the candidates ``cand`` (sorted flat texel
    indices), as positions in ``cand``, selected from a grid's neighbour table."""
    indptr, indices = table
    position = np.full(indptr.size - 1, -1, np.int64)
    position[cand] = np.arange(cand.size)
    flat, counts = _rows_of(indptr, cand)
    i, j = np.repeat(np.arange(cand.size), counts), position[indices[flat]]
    inside = j >= 0
    return i[inside], j[inside]


def _rows_of(indptr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The entries of CSR rows ``rows``, in row order: ``(flat entry indices, entries per row)``."""
    starts, counts = indptr[rows], indptr[rows + 1] - indptr[rows]
    first = np.cumsum(counts) - counts
    return np.arange(int(counts.sum())) + np.repeat(starts - first, counts), counts


def _smoothed_excess(centres: np.ndarray, points: np.ndarray, weight: np.ndarray, smooth: float) -> np.ndarray:
    """``sum_s weight_s [centre_c . point_s >= cos(smooth)]`` per centre ``(C,)``: unit ``(C, 3)``, ``(S, 3)``."""
    c, p = _pairs_within(centres, points, smooth)
    return np.bincount(c, weights=weight[p], minlength=centres.shape[0])


class _PeakSearch:
    """The peaks of one capture at one level, taken one after another (:func:`extract_lights`).

    The smoothed excess of every candidate is summed once, over the candidate pairs within
    ``smooth`` (:func:`_pairs_within`); clamping a peak changes only its texels' excess, so only their
    pairs are updated.  The centre and the texels chosen are :func:`_clamp_peak`'s (the same
    centres, the same sums up to their order), for at most :data:`MAX_SMOOTHED` candidates.
    """

    def __init__(self, lum: np.ndarray, omega: np.ndarray, dirs: np.ndarray, level: float, smooth: float,
                 table: tuple[np.ndarray, np.ndarray] | None = None):
        self.level, self.omega, self.dirs = level, omega, dirs
        self.cand = _candidates(lum, level)
        # both orders; a texel's own excess: below.  From the grid's table when there is one (the same pairs)
        self.i, self.j = _candidate_pairs(table, self.cand) if table is not None else _pairs_within(
            dirs[self.cand], None, smooth)
        self.weight = (lum[self.cand] - level) * omega[self.cand]
        if np.any(np.diff(self.i) < 0):  # the k-d tree's pairs: sorted by i (the table's already are)
            order = np.argsort(self.i, kind="stable")
            self.i, self.j = self.i[order], self.j[order]
        self.ptr = np.searchsorted(self.i, np.arange(self.cand.size + 1))  # CSR rows of the pairs
        self.smoothed = self.weight + np.bincount(self.i, weights=self.weight[self.j], minlength=self.cand.size)
        self.alive = np.ones(self.cand.size, bool)
        self.by_lum = np.argsort(-lum[self.cand], kind="stable")  # candidate positions, brightest first

    def peak(self, lum: np.ndarray, radius: float) -> np.ndarray | None:
        """The texels of the next peak (flat indices), or None when no candidate is left."""
        order = self.by_lum[self.alive[self.by_lum]][:MAX_CENTRES]  # the brightest live candidates
        if order.size == 0:
            return None
        centre = self.cand[order[int(np.argmax(self.smoothed[order]))]]
        texels = self.cand[self.alive]
        return texels[self.dirs[texels] @ self.dirs[centre] >= np.cos(np.radians(radius))]

    def clamped(self, pick: np.ndarray, lum: np.ndarray) -> None:
        """Update the sums after the texels ``pick`` took their new luminance ``lum[pick]``."""
        pos = np.searchsorted(self.cand, pick)
        alive = lum[pick] > self.level * (1.0 + 1e-6)
        delta = np.zeros(self.cand.size)
        delta[pos] = np.where(alive, (lum[pick] - self.level) * self.omega[pick], 0.0) - self.weight[pos]
        self.weight[pos] += delta[pos]
        self.alive[pos] = alive
        if alive.any():  # a texel still above the level changed its luminance: the order changes
            self.by_lum = np.argsort(-lum[self.cand], kind="stable")
        changed = pos[delta[pos] != 0.0]  # their pairs (i, changed) are the pairs (changed, j): symmetric
        flat, counts = _rows_of(self.ptr, changed)
        np.add.at(self.smoothed, self.j[flat], np.repeat(delta[changed], counts))
        self.smoothed[pos] += delta[pos]


def _candidates(lum: np.ndarray, level: float) -> np.ndarray:
    return np.flatnonzero(lum > level * (1.0 + 1e-6))  # a texel clamped to the level (float32) is not a peak


def _clamp_peak(rad, lum, omega, dirs, level: float, radius: float, smooth: float):
    """:func:`peak_excess` at an absolute luminance ``level`` on flat texel arrays ``(T, 3)``, ``(T,)``."""
    cand = _candidates(lum, level)
    if cand.size == 0:
        return None
    weight = (lum[cand] - level) * omega[cand]
    centres = cand[np.argsort(-lum[cand], kind="stable")[:MAX_CENTRES]]
    strong = np.argsort(-weight, kind="stable")[:MAX_SMOOTHED]  # the smoothing sums over these
    smoothed = _smoothed_excess(dirs[centres], dirs[cand[strong]], weight[strong], smooth)
    centre = centres[int(np.argmax(smoothed))]
    pick = cand[dirs[cand] @ dirs[centre] >= np.cos(np.radians(radius))]
    return pick, _excess(rad, lum, pick, level)


def _excess(rad, lum, pick, level: float) -> np.ndarray:
    """``L_t - L'_t`` (float64, ``(K, 3)``) of the texels ``pick`` clamped to luminance ``level`` (module doc)."""
    original = rad[pick].astype(np.float64)
    clamped = (original * (level / lum[pick])[:, None]).astype(np.float32)
    return original - clamped.astype(np.float64)


def separate_peak(env: Environment, threshold: float = THRESHOLD, radius: float = RADIUS, smooth: float = SMOOTH,
                  source: str | None = None) -> tuple[Environment, SeparatedLight | None]:
    """Split ``env`` into ``(residual, light)`` (module doc); ``(env, None)`` when no texel exceeds the threshold.

    The residual has ``env``'s layout and shape (float32); residual + excess
    reproduces ``env`` exactly (:func:`peak_excess`).  ``source`` names the
    capture in the light's record (default ``env.source``).
    """
    found = peak_excess(env, threshold, radius, smooth)
    if found is None:
        return env, None
    pick, excess = found
    data = env.radiance().copy()
    data[pick] = (data[pick].astype(np.float64) - excess).astype(np.float32)
    residual = Environment(data.reshape(env.data.shape), env.layout, env.source)
    return residual, disc_of(env, pick, excess, source=source or env.source)


def disc_of(env: Environment, pick: np.ndarray, excess: np.ndarray, source: str | None = None) -> SeparatedLight:
    """The uniform disc with the excess's power, direction and spread (module doc)."""
    omega = env.solid_angles()[pick]
    dirs = env.texel_directions()[pick]
    d, angle = _disc_shape(_luminance(excess) * omega, dirs, omega)
    power = excess.T @ omega
    total = float(_luminance(env.radiance()) @ env.solid_angles())
    return SeparatedLight(d, power, angle, float(_luminance(power) / total), "dome-peak", source)


def _disc_shape(u: np.ndarray, dirs: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, float]:
    """``(d, angle)``: the excess-weighted mean direction and the angular diameter (degrees) of the
    uniform disc with the excess's mean cosine about it (module doc); ``u``: the texels' ``Y(X_t) w_t``."""
    mean_dir = u @ dirs
    d = mean_dir / np.linalg.norm(mean_dir)
    mean_cos = float(u @ ((dirs @ d) * (1.0 - omega / (4.0 * np.pi))) / u.sum())
    return d, disc_angle(mean_cos)


def disc_angle(mean_cos: float) -> float:
    """The angular diameter (degrees) of the uniform disc whose mean cosine about its axis is ``mean_cos``:
    ``cos theta = 2 <cos> - 1`` (module doc)."""
    half = float(np.arccos(np.clip(2.0 * mean_cos - 1.0, -1.0, 1.0)))
    return float(np.degrees(2.0 * half))


__all__ = ["SeparatedLight", "separate_peak", "peak_excess", "disc_of", "disc_angle", "from_distant_light",
           "extract_lights", "LUMINANCE", "THRESHOLD", "RADIUS"]


def extract_lights(env: Environment, count: int, threshold: float, radius: float,
                   min_share: float = 0.0) -> tuple[Environment, np.ndarray]:
    """Split up to ``count`` peaks off ``env``: ``(residual, lights (k, 7) float32)``, ``k <= count``.

    Each row is a probe light, ``[direction xyz, power rgb, angle]``
    (:mod:`usd_shexp.model.probe_lights`): the direction, power and angular
    diameter (degrees) of :func:`disc_of`.  Peaks are taken one at a time from what is left, the
    brightest first, all against one level: ``threshold`` x the mean
    luminance of ``env`` itself (so a peak already clamped to the level is
    never split again); the search stops when nothing exceeds it, so an
    overcast sky keeps all its light in the residual (``k = 0``), and when
    a peak's excess carries no more than ``min_share`` of ``env``'s
    luminance power (``sum_t Y(L_t) omega_t``): a light that small is not
    worth its 28 bytes and its shader terms, and stays in the residual.  The
    texel arrays are shared between the peaks (one luminance pass).  It
    runs on one BLAS thread (:func:`usd_shexp.task_pool.one_blas_thread`):
    the level's sum over the texels decides ties between peaks (a
    mirror-symmetric scene's), so a threaded BLAS would give other lights,
    or the same in another order, than the bake's fit got.
    """
    with one_blas_thread():
        return _extract_lights(env, count, threshold, radius, min_share)


def _extract_lights(env: Environment, count: int, threshold: float, radius: float,
                    min_share: float) -> tuple[Environment, np.ndarray]:
    if threshold <= 0 or radius <= 0:
        raise ValueError(f"threshold and radius must be positive, got {threshold}, {radius}")
    omega, dirs = env.solid_angles(), env.texel_directions()
    rad = env.radiance()
    lum = _luminance(rad)
    mean = float(lum @ omega / omega.sum())
    floor = max(float(min_share), 0.0) * float(lum @ omega)
    level = threshold * mean
    lights, search = [], None
    for _ in range(max(int(count), 0) if mean > 0 else 0):
        if search is None and _candidates(lum, level).size <= MAX_SMOOTHED:
            table = _grid_neighbours(env.layout, tuple(env.shape), SMOOTH)  # shared by the grid's captures
            search = _PeakSearch(lum, omega, dirs, level, SMOOTH, table)
        if search is not None:  # the peaks of one search (its sums kept up to date)
            pick = search.peak(lum, radius)
            found = None if pick is None else (pick, _excess(rad, lum, pick, level))
        else:  # more candidates than the smoothing sums over: each peak searched afresh
            found = _clamp_peak(rad, lum, omega, dirs, level, radius, SMOOTH)
        if found is None:
            break
        pick, excess = found
        u = _luminance(excess) * omega[pick]
        if not u.sum() > floor:
            break
        if not lights:
            rad = rad.copy()
        rad[pick] = (rad[pick].astype(np.float64) - excess).astype(np.float32)
        lum[pick] = _luminance(rad[pick])
        if search is not None:
            search.clamped(pick, lum)
        d, angle = _disc_shape(u, dirs[pick], omega[pick])
        lights.append(np.concatenate([d, excess.T @ omega[pick], [angle]]))
    if not lights:
        return env, np.zeros((0, 7), np.float32)
    return Environment(rad.reshape(env.data.shape), env.layout, env.source), np.asarray(lights, np.float32)
