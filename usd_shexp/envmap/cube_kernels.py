"""Compiled reads of cube maps: the seamless bilinear read, trilinear lookups, lat-long resampling both ways.

:func:`cube_bilinear` is :meth:`usd_shexp.envmap.environment.Environment.cube_bilinear`
(with :func:`usd_shexp.envmap.cubemap.direction_to_face`) written out for one
direction, in float64; :func:`cube_lookup` is
:meth:`Environment.lookup` of a cube (bilinear within a level, linear between
levels: ``(1 - f) L_k + f L_k+1``, the upper level read only where
``f > 0``), the same values element by element (what
:meth:`usd_shexp.baselines.splitsum.SplitSum.evaluate` reads).

:func:`cube_to_latlong` is :meth:`Environment._resample` for a cube source
and a lat-long target, in one pass without the ``(k H, k W, 3)``
temporaries.  Each target texel ``(j, i)`` of an ``H x 2H`` lat-long is the
solid-angle-weighted mean of its ``k x k`` sub-texels::

    L(j, i) = sum_ab omega_a L(d_ab) / sum_ab omega_a

with ``d_ab`` the sub-texel centre direction (:func:`usd_shexp.envmap.latlong.texel_directions`
of the ``kH x kW`` grid), ``omega_a`` its exact solid angle (a function of the
sub-row only, :func:`usd_shexp.envmap.latlong.texel_solid_angles`) and ``L(d)`` the
source's trilinear lookup at ``lod = max(0, 1/2 log2(T_source / T_sub))``.
:func:`latlong_splat` goes the other way, a lat-long onto a cube by the
area-weighted box filter of its sub-texels (each to the cube texel holding
its centre), as sums, for a whole image or a few texels alike.
Float64 throughout, float32 out; the work is spread over numba's threads
(by target row or by direction; the splat's sums on one thread), each value
computed in a fixed order (independent of the thread count).  Compiled by numba on first use and
cached on disk.
"""

from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np

from usd_shexp.envmap import latlong


@numba.njit(cache=True, inline="always")
def face_coordinates(x, y, z):  # pragma: no cover - compiled
    """``(face, s, t)`` of the direction ``(x, y, z)``: :func:`usd_shexp.envmap.cubemap.direction_to_face`
    (ties to X, then Y; ``s, t`` clamped to [-1, 1]) written out for one direction."""
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax >= ay and ax >= az:
        major = ax
        if x > 0:
            face, s, t = 0, z, -y
        else:
            face, s, t = 1, -z, -y
    elif ay >= az:
        major = ay
        if y > 0:
            face, s, t = 2, x, -z
        else:
            face, s, t = 3, x, z
    else:
        major = az
        if z > 0:
            face, s, t = 4, -x, -y
        else:
            face, s, t = 5, x, -y
    inv = 1.0 / major if major > 0 else 1.0
    s = min(max(s * inv, -1.0), 1.0)
    t = min(max(t * inv, -1.0), 1.0)
    return face, s, t


@numba.njit(cache=True, inline="always")
def cube_bilinear(flat, base, p, x, y, z):  # pragma: no cover - compiled
    """Seamless bilinear RGB (a float64 triple) of a padded cube level along ``(x, y, z)``.

    The level is ``(6, p, p, 3)`` (``p = F + 2``, the one-texel border of
    :meth:`Environment.cube_bilinear`) flattened into ``flat`` from index
    ``base``.  :func:`usd_shexp.envmap.cubemap.direction_to_face` (ties to X, then Y)
    and :meth:`Environment.cube_bilinear`, written out for one direction.
    """
    face, s, t = face_coordinates(x, y, z)
    size = p - 2
    fx = (s + 1.0) * (0.5 * size) + 0.5
    fy = (t + 1.0) * (0.5 * size) + 0.5
    x0 = min(int(fx), size)
    y0 = min(int(fy), size)
    fx -= x0
    fy -= y0
    i00 = base + ((face * p + y0) * p + x0) * 3
    i10 = i00 + 3 * p
    r0 = _mix(flat, i00, i10, fx, fy, 0)
    r1 = _mix(flat, i00, i10, fx, fy, 1)
    r2 = _mix(flat, i00, i10, fx, fy, 2)
    return r0, r1, r2


@numba.njit(cache=True, inline="always")
def _mix(flat, i00, i10, fx, fy, c):  # pragma: no cover - compiled
    # as numpy evaluates it on float32 texels: the differences in float32, the rest in float64
    c00, c10 = flat[i00 + c], flat[i10 + c]
    top = np.float64(c00) + np.float64(flat[i00 + 3 + c] - c00) * fx
    bot = np.float64(c10) + np.float64(flat[i10 + 3 + c] - c10) * fx
    return top + (bot - top) * fy


@numba.njit(parallel=True, cache=True)
def _latlong_kernel(lo_img, hi_img, p_lo, p_hi, frac, sin_lat, cos_lat, sin_lon, cos_lon, omega, k, out):  # pragma: no cover
    """``out (H, W, 3)`` float32 from flattened padded levels ``lo_img``/``hi_img`` (sizes ``p_lo``,
    ``p_hi``) mixed by ``frac`` (0: ``lo`` only).

    ``sin_lat, cos_lat, omega``: per sub-row ``(kH,)``; ``sin_lon, cos_lon``: per sub-column ``(kW,)``.
    """
    h, w = out.shape[0], out.shape[1]
    for j in numba.prange(h):
        for i in range(w):
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            ws = 0.0
            for a in range(k):
                r = j * k + a
                sl, cl, om = sin_lat[r], cos_lat[r], omega[r]
                ws += om * k
                for b in range(k):
                    q = i * k + b
                    x, y, z = sin_lon[q] * cl, sl, cos_lon[q] * cl
                    v0, v1, v2 = cube_bilinear(lo_img, 0, p_lo, x, y, z)
                    if frac > 0.0:
                        u0, u1, u2 = cube_bilinear(hi_img, 0, p_hi, x, y, z)
                        v0 = v0 * (1.0 - frac) + u0 * frac
                        v1 = v1 * (1.0 - frac) + u1 * frac
                        v2 = v2 * (1.0 - frac) + u2 * frac
                    acc0 += v0 * om
                    acc1 += v1 * om
                    acc2 += v2 * om
            out[j, i, 0] = acc0 / ws
            out[j, i, 1] = acc1 / ws
            out[j, i, 2] = acc2 / ws


@numba.njit(parallel=True, cache=True)
def _lookup_kernel(flat, bases, sizes, dirs, lod, max_lod, out):  # pragma: no cover - compiled
    """``out (N, 3)``: trilinear reads of the flattened padded levels along ``dirs (N, 3)`` at ``lod (N,)``."""
    for i in numba.prange(dirs.shape[0]):
        level = min(max(lod[i], 0.0), np.float64(max_lod))
        k = int(np.floor(level))
        f = level - k
        x, y, z = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        r0, r1, r2 = cube_bilinear(flat, bases[k], sizes[k], x, y, z)
        if k < max_lod and f > 0.0:
            u0, u1, u2 = cube_bilinear(flat, bases[k + 1], sizes[k + 1], x, y, z)
            r0 = r0 * (1.0 - f) + u0 * f
            r1 = r1 * (1.0 - f) + u1 * f
            r2 = r2 * (1.0 - f) + u2 * f
        out[i, 0] = r0
        out[i, 1] = r1
        out[i, 2] = r2


@numba.njit(parallel=True, cache=True)
def _splat_map_kernel(sin_lat, cos_lat, sin_lon, cos_lon, face, out):  # pragma: no cover - compiled
    """``out (sub H, sub W)``: the flat cube texel ``(f F + row) F + col`` holding each sub-texel's centre,
    ``col = floor((s + 1) F / 2)`` (clipped; :func:`face_coordinates`).  Each entry on its own."""
    for r in numba.prange(out.shape[0]):
        sl, cl = sin_lat[r], cos_lat[r]
        for q in range(out.shape[1]):
            f, s, t = face_coordinates(sin_lon[q] * cl, sl, cos_lon[q] * cl)
            col = min(int((s + 1.0) * (0.5 * face)), face - 1)
            row = min(int((t + 1.0) * (0.5 * face)), face - 1)
            out[r, q] = (f * face + row) * face + col


@numba.njit(cache=True)
def _splat_image_kernel(img, sub, omega, row_ptr, run_start, run_texel, sums, weights):  # pragma: no cover
    """Every texel of ``img (H, W, 3)`` onto the cube by runs: a run is the sub-texels ``[q0, q1)`` of one
    sub-row ``r`` that fall in one cube texel ``k`` (``run_start``, ``run_texel``; sub-row ``r``'s runs are
    ``row_ptr[r]:row_ptr[r + 1]``), and adds ``sums[k] += omega_r sum_q img[j, q // sub]`` (a difference of
    the sub-row's prefix sums) and ``weights[k] += omega_r (q1 - q0)``.  One thread, fixed order."""
    h, w = img.shape[0], img.shape[1]
    prefix = np.zeros((w * sub + 1, 3))
    for j in range(h):
        for q in range(w * sub):
            for c in range(3):
                prefix[q + 1, c] = prefix[q, c] + img[j, q // sub, c]
        for r in range(j * sub, (j + 1) * sub):
            for n in range(row_ptr[r], row_ptr[r + 1]):
                q0 = run_start[n]
                q1 = run_start[n + 1] if n + 1 < row_ptr[r + 1] else w * sub
                k = run_texel[n]
                weights[k] += omega[r] * (q1 - q0)
                for c in range(3):
                    sums[k, c] += omega[r] * (prefix[q1, c] - prefix[q0, c])


@numba.njit(cache=True)
def _splat_texels_kernel(index, values, width, sub, omega, texel_map, sums, weights):  # pragma: no cover - compiled
    """The texels ``index[n]`` (flat ``j W + i``) of ``values (N, C)`` onto the cube: per sub-texel
    ``(r, q)``, ``k = texel_map[r, q]``, ``sums[k] += values[n] omega_r``, ``weights[k] += omega_r``.
    One thread, texels in order."""
    for n in range(index.shape[0]):
        j, i = index[n] // width, index[n] % width
        for a in range(sub):
            r = j * sub + a
            for b in range(sub):
                k = texel_map[r, i * sub + b]
                weights[k] += omega[r]
                for c in range(values.shape[1]):
                    sums[k, c] += values[n, c] * omega[r]


def padded_levels(env) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A cube's padded mip levels (:meth:`Environment.cube_bilinear`'s) flattened one after the
    other: ``flat``, the index ``bases[k]`` where level ``k`` starts and its padded size ``sizes[k]``."""
    padded = env._padded
    sizes = np.array([p.shape[1] for p in padded], dtype=np.int64)
    bases = np.concatenate([[0], np.cumsum([p.size for p in padded])[:-1]]).astype(np.int64)
    return np.concatenate([p.ravel() for p in padded]), bases, sizes


def cube_lookup(env, dirs: np.ndarray, lod) -> np.ndarray:
    """``env.lookup(dirs, lod)`` of a cube ``env``, compiled: ``(N, 3)`` float64, the same values."""
    d = np.ascontiguousarray(np.atleast_2d(np.asarray(dirs, dtype=np.float64)))
    lod = np.ascontiguousarray(np.broadcast_to(np.asarray(lod, dtype=np.float64), d.shape[:1]))
    out = np.empty((d.shape[0], 3))
    _lookup_kernel(*padded_levels(env), d, lod, env.max_lod, out)
    return out


def cube_to_latlong(env, height: int, supersample: int = 4) -> np.ndarray:
    """``(height, 2 height, 3)`` float32: the cube ``env`` area-averaged onto a lat-long.

    The values of ``env._resample('latlong', (height, 2 height), supersample)``
    up to float64 rounding (summation order).
    """
    k = int(supersample)
    h, w = int(height), 2 * int(height)
    sub_t = h * k * w * k
    lod = float(np.clip(max(0.0, 0.5 * np.log2(env.texel_count / sub_t)), 0.0, env.max_lod))
    lo = int(np.floor(lod))
    frac = lod - lo if lo < env.max_lod else 0.0
    padded = env._padded
    lo_img = padded[lo]
    hi_img = padded[lo + 1] if frac > 0.0 else lo_img
    lat = np.pi / 2 - (np.arange(h * k) + 0.5) * np.pi / (h * k)
    lon = np.pi - (np.arange(w * k) + 0.5) * 2 * np.pi / (w * k)
    omega = np.ascontiguousarray(latlong.texel_solid_angles(h * k, w * k)[:, 0])
    out = np.empty((h, w, 3), dtype=np.float32)
    _latlong_kernel(lo_img.ravel(), hi_img.ravel(), lo_img.shape[1], hi_img.shape[1], frac, np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon), omega, k, out)
    return out


def splat_subdivision(height: int, face: int) -> int:
    """Sub-texels per edge of a ``height``-row lat-long texel in :func:`latlong_splat`: ``ceil(16 F / H)``
    (at least 1), so that a sub-texel (``pi / (sub H)``) is at most a quarter of the smallest texel of
    a face-``F`` cube (about ``0.88 / F`` radians across, at the corners)."""
    return max(1, -(-16 * int(face) // int(height)))


@lru_cache(maxsize=2)
def _splat_grid(height: int, face: int, sub: int):
    """What :func:`latlong_splat` needs of a grid, computed once (read-only): the sub-rows' solid angles
    ``omega (sub H,)`` (:func:`usd_shexp.envmap.latlong.texel_solid_angles` of the ``sub H x sub W`` grid),
    the cube texel of every sub-texel ``(sub H, sub W)`` int32, and its runs along the sub-rows:
    ``row_ptr (sub H + 1,)``, ``run_start``, ``run_texel``."""
    h, w = height * sub, 2 * height * sub
    lat = np.pi / 2 - (np.arange(h) + 0.5) * np.pi / h
    lon = np.pi - (np.arange(w) + 0.5) * 2 * np.pi / w
    texel_map = np.empty((h, w), np.int32)
    _splat_map_kernel(np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon), int(face), texel_map)
    omega = np.ascontiguousarray(latlong.texel_solid_angles(h, w)[:, 0])
    change = np.ones((h, w), bool)
    change[:, 1:] = texel_map[:, 1:] != texel_map[:, :-1]
    flat = np.flatnonzero(change)
    row_ptr = np.searchsorted(flat, np.arange(h + 1) * w).astype(np.int64)
    run_start = (flat % w).astype(np.int64)
    run_texel = texel_map.reshape(-1)[flat].astype(np.int64)
    for a in (omega, texel_map, row_ptr, run_start, run_texel):
        a.flags.writeable = False
    return omega, texel_map, row_ptr, run_start, run_texel


def latlong_splat(height: int, values: np.ndarray, face: int, index: np.ndarray | None = None,
                  sub: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The area-weighted box filter of lat-long texels onto a face-``F`` cube, as sums.

    Each texel ``t`` of an ``H x 2H`` lat-long is cut into ``sub x sub`` sub-texels (default
    :func:`splat_subdivision`), each of its exact solid angle ``omega_ab``
    (:func:`usd_shexp.envmap.latlong.texel_solid_angles` of the ``sub H x sub W`` grid; they sum
    to the texel's), and each goes to the cube texel that holds its centre direction
    (:func:`usd_shexp.envmap.cubemap.direction_to_face`, the texel ``floor((s + 1) F / 2)``)::

        sums[c]    = sum_{sub-texels ab in c} values[t(ab)] omega_ab      (6F^2, C) float64
        weights[c] = sum_{sub-texels ab in c} omega_ab                    (6F^2,)   float64

    ``sums / weights`` is the cube texel's area-weighted mean (a constant stays that constant);
    the sums are linear in ``values``, so the sums of some texels (a peak's) are their share of
    the whole.  ``index`` None: ``values`` is the whole image ``(H, 2H, 3)``; otherwise ``values
    (N, C)`` of the texels ``index (N,)`` (flat ``j W + i``), each sub-texel in the same cube texel
    as in the whole image's sums.  Compiled, on one thread (the order of the sums is fixed); the
    grid's sub-texel map is built once per ``(H, F, sub)``.
    """
    h, w = int(height), 2 * int(height)
    sub = splat_subdivision(h, face) if sub is None else int(sub)
    omega, texel_map, row_ptr, run_start, run_texel = _splat_grid(h, int(face), sub)
    weights = np.zeros(6 * face * face)
    if index is None:
        sums = np.zeros((6 * face * face, 3))
        img = np.ascontiguousarray(values, np.float32).reshape(h, w, 3)
        _splat_image_kernel(img, sub, omega, row_ptr, run_start, run_texel, sums, weights)
    else:
        values = np.ascontiguousarray(np.asarray(values, np.float64).reshape(len(index), -1))
        sums = np.zeros((6 * face * face, values.shape[1]))
        _splat_texels_kernel(np.ascontiguousarray(index, np.int64), values, w, sub, omega, texel_map, sums, weights)
    return sums, weights

__all__ = ["cube_bilinear", "cube_lookup", "cube_to_latlong", "face_coordinates", "latlong_splat",
           "padded_levels", "splat_subdivision"]
