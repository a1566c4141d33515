"""The fit's working capture: a finer capture reduced once to the fit's cube, its peaks kept sharp.

The fit needs the capture on a face-``target_face`` cube (the targets) and
searches it for peaks (the probe lights).  A capture finer than a face-``F``
cube (``F``: :meth:`usd_shexp.fitting.fit_settings.FitSettings.working_face`,
64 by default, the bake's captures) is reduced to one first, and both run
there: a lat-long of any size (by :func:`usd_shexp.envmap.cube_kernels.latlong_splat`,
the area-weighted box filter of its sub-texels), or a cube of face ``F 2^k``
(its box mip, :meth:`Environment.to_cube`).  Written ``R`` for that linear
reduction, a reduced texel ``c`` is ``R(L)_c = sum_t r_ct L_t / sum_t r_ct``
with ``r_ct`` the solid angle of fine texel ``t`` that falls in ``c``.

The peaks keep the fine texels' accuracy.  The level ``T = threshold x
Y_mean`` and every fine texel's excess ``X_t = L_t - L'_t`` (``L'_t``: the
texel clamped to luminance ``T``, :mod:`usd_shexp.fitting.light_separation`)
are computed at the capture's own resolution, and the sums a disc is made of
are reduced with ``R``, per reduced texel ``c`` (``u_t = Y(X_t)``, ``l_t``
the fine texel's centre and ``w_t`` its solid angle)::

    S_c = sum_t r_ct [X_t, u_t l_t, u_t l_t (1 - w_t / 4 pi), u_t]      (10 numbers)

The peak search of :mod:`usd_shexp.fitting.light_separation` runs on the
reduced grid with ``S_c``'s last entry (the excess's luminance power) as
the texel's excess ``(Y_c - T) w_c``: the centre is the candidate of largest
smoothed excess among the brightest, the peak every candidate within
``radius`` of it.  The disc of a peak ``K`` is
:func:`usd_shexp.fitting.light_separation.disc_of`'s, from the sums
``S_K = sum_{c in K} S_c``: power ``S_K[0:3]``, direction ``d = normalize(
S_K[3:6])``, ``<cos> = d . S_K[6:9] / S_K[9]``, ``cos theta = 2 <cos> - 1``:
the values of the fine texels in ``K``'s footprint, however much smaller
than a reduced texel the source is.  The residual is ``R`` of the clamped
fine capture, ``R(L)_c - sum_t r_ct X_t / sum_t r_ct`` on the peaks'
texels (``R`` is linear), a face-``F`` cube.  It differs from
:func:`usd_shexp.fitting.light_separation.extract_lights` on the fine capture
only where the reduced texels of a peak's rim hold fine texels the fine
search would have left (or taken): the centre and the ``radius`` test move
by at most a reduced texel.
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

#: Entries of a texel's peak sums ``S_c`` (module doc): excess RGB, ``u l``, ``u l (1 - w / 4 pi)``, ``u``.
SUMS = 10


def finer(env: Environment, face: int) -> bool:
    """Whether ``env`` is reduced to a face-``face`` cube first: a lat-long, or a cube of face ``face 2^k``, k >= 1."""
    if face <= 0:
        return False
    if env.layout == LATLONG:
        return True
    size = env.shape[1]
    return size > face and size % face == 0 and (size // face) & (size // face - 1) == 0


def _reduce_image(env: Environment, face: int) -> tuple[np.ndarray, np.ndarray]:
    """``(R(L) (6F^2, 3) float64, the reduced texels' weights sum_t r_ct (6F^2,))`` (module doc)."""
    if env.layout == CUBE:
        return env.to_cube(face).radiance().astype(np.float64), _solid_angles(CUBE, (6, face, face)).reshape(-1)
    from usd_shexp.envmap.cube_kernels import latlong_splat  # compiled (numba): loaded on first use

    sums, weights = latlong_splat(env.shape[0], env.data, face)
    return sums / np.maximum(weights, 1e-300)[:, None], weights


def reduced(env: Environment, face: int) -> Environment:
    """``env`` as a face-``face`` cube when it is :func:`finer` (the module's ``R``), else ``env`` itself."""
    if not finer(env, face):
        return env
    rad, _ = _reduce_image(env, face)
    return Environment(rad.astype(np.float32).reshape(6, face, face, 3), CUBE, env.source)


def _fine_directions(env: Environment, index: np.ndarray) -> np.ndarray:
    """Unit centre directions ``(N, 3)`` of the flat texels ``index`` of ``env``: those of
    :meth:`Environment.texel_directions`, for a lat-long without the whole grid's."""
    if env.layout != LATLONG:
        return env.texel_directions()[index]
    h, w = env.shape
    lat = np.pi / 2 - (np.arange(h) + 0.5) * np.pi / h  # usd_shexp.envmap.latlong.texel_directions
    lon = np.pi - (np.arange(w) + 0.5) * 2 * np.pi / w
    j, i = np.divmod(index, w)
    cl = np.cos(lat)[j]
    return np.stack([np.sin(lon)[i] * cl, np.sin(lat)[j], np.cos(lon)[i] * cl], axis=-1)


def _reduce_sums(env: Environment, face: int, index: np.ndarray, values: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``sum_t r_ct values_t`` per reduced texel, ``(6F^2, C)``, for the fine texels ``index`` (module doc);
    ``omega``: their solid angles (a cube's texels nest: ``r_ct = w_t`` in their parent)."""
    if env.layout == LATLONG:
        from usd_shexp.envmap.cube_kernels import latlong_splat  # compiled (numba): loaded on first use

        return latlong_splat(env.shape[0], values, face, index)[0]
    size = env.shape[1]
    shift = (size // face).bit_length() - 1
    f, rc = np.divmod(index, size * size)
    row, col = np.divmod(rc, size)
    parent = (f * face + (row >> shift)) * face + (col >> shift)
    weighted = values * omega[:, None]
    return np.stack([np.bincount(parent, weights=weighted[:, k], minlength=6 * face * face)
                     for k in range(values.shape[1])], axis=-1)


def _texel_solid_angles(env: Environment, index: np.ndarray) -> np.ndarray:
    """Exact solid angles ``(N,)`` of the flat texels ``index`` (:meth:`Environment.solid_angles`'),
    from a lat-long's rows or a cube's face without the whole grid's."""
    if env.layout == LATLONG:
        return _solid_angles(LATLONG, (env.shape[0], 1))[:, 0][index // env.shape[1]] * (1.0 / env.shape[1])
    size = env.shape[1]
    return _solid_angles(CUBE, (6, size, size))[0].reshape(-1)[index % (size * size)]


def _luminance_power(env: Environment, lum: np.ndarray) -> float:
    """``sum_t Y_t w_t`` (float64) of the texels' luminance ``lum (T,)``, summed along lat-long rows
    (one solid angle a row) or across a cube's faces (one a face texel) first."""
    if env.layout == LATLONG:
        rows = lum.reshape(env.shape).sum(axis=1, dtype=np.float64)
        return float(rows @ _solid_angles(LATLONG, (env.shape[0], 1))[:, 0]) / env.shape[1]
    size = env.shape[1]
    texels = lum.reshape(6, size * size).sum(axis=0, dtype=np.float64)
    return float(texels @ _solid_angles(CUBE, (6, size, size))[0].reshape(-1))


def _fine_candidates(rad: np.ndarray, lum32: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """``(index, luminance)`` of the texels above ``level`` (:func:`usd_shexp.fitting.light_separation._candidates`,
    float64 luminance), from the float32 luminance ``lum32`` a little below it: the same texels, the same values."""
    pre = np.flatnonzero(lum32 > np.float32(level * (1.0 - 1e-4)))
    lum = _luminance(rad[pre])
    keep = _candidates(lum, level)
    return pre[keep], lum[keep]


def split_lights(env: Environment, face: int, count: int, threshold: float, radius: float,
                 min_share: float = 0.0) -> tuple[Environment, np.ndarray]:
    """``(residual, lights (k, 7) float32)``, :func:`extract_lights`' contract, on the working cube.

    A capture that is :func:`finer` than a face-``face`` cube is searched on that cube with its
    fine texels' sums (module doc), and the residual is that cube; any other goes to
    :func:`extract_lights` as it is.
    """
    if not finer(env, face):
        return extract_lights(env, count, threshold, radius, min_share)
    if threshold <= 0 or radius <= 0:
        raise ValueError(f"threshold and radius must be positive, got {threshold}, {radius}")
    lum32 = env.radiance() @ LUMINANCE.astype(np.float32)  # float32: the search's level and pre-selection
    power = _luminance_power(env, lum32)
    level, floor = threshold * power / (4.0 * np.pi), max(float(min_share), 0.0) * power
    image, weights = _reduce_image(env, face)
    lights = []
    cand, lum = _fine_candidates(env.radiance(), lum32, level) if count > 0 and power > 0 else (np.zeros(0, int), None)
    if cand.size:
        rad = env.radiance()[cand]
        excess = _excess(rad, lum, np.arange(cand.size), level)  # (K, 3) float64, at the capture's resolution
        u, dirs, omega = _luminance(excess)[:, None], _fine_directions(env, cand), _texel_solid_angles(env, cand)
        values = np.concatenate([excess, u * dirs, u * dirs * (1.0 - omega / (4.0 * np.pi))[:, None], u], axis=1)
        sums = _reduce_sums(env, face, cand, values, omega)  # (6F^2, 10)
        omega_r = _solid_angles(CUBE, (6, face, face)).reshape(-1)
        density = sums[:, 9] / omega_r  # the reduced texel's excess luminance: Y_c - T
        table = _grid_neighbours(CUBE, (6, face, face), SMOOTH)
        search = _PeakSearch(density, omega_r, _directions(CUBE, (6, face, face)).reshape(-1, 3), 0.0, SMOOTH, table)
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
        if lights:
            image = image - np.where(taken[:, None], sums[:, :3] / weights[:, None], 0.0)
    residual = Environment(np.maximum(image, 0.0).astype(np.float32).reshape(6, face, face, 3), CUBE, env.source)
    return residual, np.asarray(lights, np.float32).reshape(-1, 7)

__all__ = ["SUMS", "finer", "reduced", "split_lights"]
