"""The fit's working capture: a lat-long reduced once to the fit's cube, its peaks kept sharp.

The fit needs the capture on a face-``target_face`` cube (the targets) and
searches it for peaks (the probe lights).  A lat-long capture (a file of
any size) is reduced to a face-``F`` cube first (``F``:
:meth:`usd_shexp.fitting.fit_settings.FitSettings.working_face`, 64 by
default, the bake's captures), and both run there.  The reduction ``R`` is
the area-weighted box filter of the lat-long's sub-texels
(:func:`usd_shexp.envmap.cube_kernels.latlong_splat`): a cube texel ``c`` is
``R(L)_c = sum_t r_ct L_t / sum_t r_ct``, with ``r_ct`` the solid angle of
lat-long texel ``t`` whose sub-texels fall in ``c``.  (A cube capture is
fitted on its own texels, as the bake's are validated: its box mip gives
the targets, :meth:`Environment.to_cube`.)

The peaks keep the lat-long's accuracy.  The level ``T = threshold x
Y_mean`` and every texel's excess ``X_t = L_t - L'_t`` (``L'_t``: the texel
clamped to luminance ``T``, :mod:`usd_shexp.fitting.light_separation`) are
computed at the file's resolution, and the sums a disc is made of are
reduced with ``R``, per cube texel ``c`` (``u_t = Y(X_t)``, ``l_t`` the
lat-long texel's centre and ``w_t`` its solid angle)::

    S_c = sum_t r_ct [X_t, u_t l_t, u_t l_t (1 - w_t / 4 pi), u_t]      (10 numbers)

The peak search of :mod:`usd_shexp.fitting.light_separation` runs on the
cube with ``S_c``'s last entry (the excess's luminance power) as the
texel's excess ``(Y_c - T) w_c``: the centre is the candidate of largest
smoothed excess among the brightest, the peak every candidate within
``radius`` of it.  The disc of a peak ``K`` is
:func:`usd_shexp.fitting.light_separation.disc_of`'s, from the sums
``S_K = sum_{c in K} S_c``: power ``S_K[0:3]``, direction ``d = normalize(
S_K[3:6])``, ``<cos> = d . S_K[6:9] / S_K[9]``, ``cos theta = 2 <cos> - 1``:
the values of the lat-long texels in ``K``'s footprint, however much
smaller than a cube texel the sun is.  The residual is ``R`` of the clamped
lat-long, ``R(L)_c - sum_t r_ct X_t / sum_t r_ct`` on the peaks' texels
(``R`` is linear), a face-``F`` cube.  It differs from
:func:`usd_shexp.fitting.light_separation.extract_lights` on the lat-long
only where the cube texels of a peak's rim hold lat-long texels the fine
search would have left (or taken): the centre and the ``radius`` test move
by at most a cube texel.
"""

from __future__ import annotations

import numpy as np

from usd_shexp.envmap.environment import CUBE, LATLONG, Environment, _directions, _solid_angles
from usd_shexp.fitting.light_separation import (
    LUMINANCE,
    SMOOTH,
    _PeakSearch,
    _candidates,
    _excess,
    _grid_neighbours,
    _luminance,
    disc_angle,
    extract_lights,
)


def finer(env: Environment, face: int) -> bool:
    """Whether ``env`` is reduced to a face-``face`` cube first: a lat-long, when ``face > 0``."""
    return face > 0 and env.layout == LATLONG


def _splat(env: Environment, face: int, values: np.ndarray | None = None, index: np.ndarray | None = None):
    """:func:`usd_shexp.envmap.cube_kernels.latlong_splat` of ``env``'s image (``values`` None) or of
    ``values`` at its texels ``index``: ``(sums (6F^2, C), weights (6F^2,))``."""
    from usd_shexp.envmap.cube_kernels import latlong_splat  # compiled (numba): loaded on first use

    return latlong_splat(env.shape[0], env.data if values is None else values, face, index)


def reduced(env: Environment, face: int) -> Environment:
    """``env`` as a face-``face`` cube when it is :func:`finer` (the module's ``R``), else ``env`` itself."""
    if not finer(env, face):
        return env
    sums, weights = _splat(env, face)
    return Environment((sums / weights[:, None]).astype(np.float32).reshape(6, face, face, 3), CUBE, env.source)


def _texels(env: Environment, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit centre directions ``(N, 3)`` and exact solid angles ``(N,)`` of the lat-long texels ``index``
    (:meth:`Environment.texel_directions`' and :meth:`~Environment.solid_angles`'), from per-row and
    per-column tables (:mod:`usd_shexp.envmap.latlong`), without the whole grid's."""
    h, w = env.shape
    lat = np.pi / 2 - (np.arange(h) + 0.5) * np.pi / h
    lon = np.pi - (np.arange(w) + 0.5) * 2 * np.pi / w
    j, i = np.divmod(index, w)
    cl = np.cos(lat)[j]
    dirs = np.stack([np.sin(lon)[i] * cl, np.sin(lat)[j], np.cos(lon)[i] * cl], axis=-1)
    return dirs, _solid_angles(LATLONG, (h, 1))[:, 0][j] * (1.0 / w)


def _fine_candidates(env: Environment, threshold: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``(index, luminance, level, power)``: the texels above ``level = threshold x Y_mean``
    (:func:`usd_shexp.fitting.light_separation._candidates`, their float64 luminance) and
    ``power = sum_t Y_t w_t``.  The power sums a float32 luminance by rows (one solid angle a row);
    the candidates are pre-selected from it a little below the level: the same texels, the same values."""
    h, w = env.shape
    lum32 = env.radiance() @ LUMINANCE.astype(np.float32)
    power = float(lum32.reshape(h, w).sum(axis=1, dtype=np.float64) @ _solid_angles(LATLONG, (h, 1))[:, 0]) / w
    level = threshold * power / (4.0 * np.pi)
    pre = np.flatnonzero(lum32 > np.float32(level * (1.0 - 1e-4)))
    lum = _luminance(env.radiance()[pre])
    keep = _candidates(lum, level)
    return pre[keep], lum[keep], level, power


def split_lights(env: Environment, face: int, count: int, threshold: float, radius: float,
                 min_share: float = 0.0) -> tuple[Environment, np.ndarray]:
    """``(residual, lights (k, 7) float32)``, :func:`extract_lights`' contract, on the working cube.

    A lat-long (:func:`finer`) is searched on the face-``face`` cube with its texels' sums (module
    doc), and the residual is that cube; any other capture goes to :func:`extract_lights` as it is.
    """
    if not finer(env, face):
        return extract_lights(env, count, threshold, radius, min_share)
    if threshold <= 0 or radius <= 0:
        raise ValueError(f"threshold and radius must be positive, got {threshold}, {radius}")
    cand, lum, level, power = _fine_candidates(env, threshold)
    floor = max(float(min_share), 0.0) * power
    image, weights = _splat(env, face)
    lights = []
    if count > 0 and power > 0 and cand.size:
        excess = _excess(env.radiance()[cand], lum, np.arange(cand.size), level)  # (K, 3) float64
        u, (dirs, omega) = _luminance(excess)[:, None], _texels(env, cand)
        values = np.concatenate([excess, u * dirs, u * dirs * (1.0 - omega / (4.0 * np.pi))[:, None], u], axis=1)
        sums = _splat(env, face, values, cand)[0]  # S_c, (6F^2, 10)
        omega_c = _solid_angles(CUBE, (6, face, face)).reshape(-1)
        density = sums[:, 9] / omega_c  # the cube texel's excess luminance: Y_c - T
        table = _grid_neighbours(CUBE, (6, face, face), SMOOTH)  # shared by every working cube
        search = _PeakSearch(density, omega_c, _directions(CUBE, (6, face, face)).reshape(-1, 3), 0.0, SMOOTH, table)
        taken = np.zeros(density.size, bool)
        for _ in range(int(count)):
            pick = search.peak(density, radius)
            if pick is None:
                break
            total = sums[pick].sum(axis=0)
            if not total[9] > floor:
                break
            d = total[3:6] / np.linalg.norm(total[3:6])
            lights.append(np.concatenate([d, total[:3], [disc_angle(float(d @ total[6:9] / total[9]))]]))
            taken[pick] = True
            density[pick] = 0.0
            search.clamped(pick, density)
        image = image - np.where(taken[:, None], sums[:, :3], 0.0)
    residual = np.maximum(image / weights[:, None], 0.0).astype(np.float32).reshape(6, face, face, 3)
    return Environment(residual, CUBE, env.source), np.asarray(lights, np.float32).reshape(-1, 7)


__all__ = ["finer", "reduced", "split_lights"]
