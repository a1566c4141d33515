"""The per-ray part of a capture's shading, compiled: one pass over the primary rays.

For a ray ``i`` of direction ``d_i`` that hits triangle ``p`` at barycentrics
``(u, v)`` (:class:`usd_shexp.capture.raycast.CaptureRenderer`)::

    side   = 1 if n_p . d_i > 0 else 0          (the ray sees the back side)
    c_k    = corner_sample[p, k] + side * S      (k = 0, 1, 2; S samples per side)
    E_i    = (1 - u - v) E[c_0] + u E[c_1] + v E[c_2]
    L_i    = L_e[p] + rho[p] (E_i / pi)

and a ray that escapes (``p < 0``) takes ``sky_i``.  All in float32, in the
order of the numpy expressions this replaces (``einsum("nk,nkc->nc", bary,
E[c])`` and ``L_e + rho * (E * float32(1 / pi))``), without fast-math, so the
values are bit-identical to them.  ``rho[p]`` is the face's constant albedo;
the caller redoes textured faces from ``E_i``.  One pass instead of numpy's
gathers of ``(H, 3, 3)`` temporaries and masked copies.  :func:`texel_means`
averages each cube texel's sub-rays the same way, in one pass.  Compiled by
numba on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(nogil=True, cache=True)
def shade_rays(prim, u, v, dirs, sky, normals, corners, samples, irradiance, emissive, albedo, out, e_hit):  # pragma: no cover - compiled
    """Fill ``out (N, 3)`` with ``L_i`` and ``e_hit (N, 3)`` with ``E_i`` (0 for escaping rays), float32.

    ``prim (N,)`` (-1: escaped), ``u, v (N,)`` float32; ``dirs, sky (N, 3)``
    float32; ``normals, emissive, albedo (T, 3)`` float32 per face;
    ``corners (T, 3)`` corner-sample indices; ``samples``: S; ``irradiance
    (2S, 3)`` float32, row ``side * S + sample``.
    """
    one = np.float32(1.0)
    zero = np.float32(0.0)
    inv_pi = np.float32(1.0 / np.pi)
    for i in range(prim.shape[0]):
        p = prim[i]
        if p < 0:
            for c in range(3):
                out[i, c] = sky[i, c]
                e_hit[i, c] = zero
            continue
        d = normals[p, 0] * dirs[i, 0] + normals[p, 1] * dirs[i, 1] + normals[p, 2] * dirs[i, 2]
        off = samples if d > zero else 0
        b1, b2 = u[i], v[i]
        b0 = one - b1 - b2
        c0, c1, c2 = corners[p, 0] + off, corners[p, 1] + off, corners[p, 2] + off
        for c in range(3):
            e = b0 * irradiance[c0, c] + b1 * irradiance[c1, c] + b2 * irradiance[c2, c]
            e_hit[i, c] = e
            out[i, c] = emissive[p, c] + albedo[p, c] * (e * inv_pi)


@numba.njit(nogil=True, cache=True)
def hit_st(prim, u, v, face_st, out):  # pragma: no cover - compiled
    """Texture coordinates at hits: ``out[j] = (1 - u - v) st[p, 0] + u st[p, 1] + v st[p, 2]``.

    ``prim (H,)``, ``u, v (H,)`` float32 (captures) or float64 (the
    irradiance gather), ``face_st (T, 3, 2)`` float32 corner coordinates;
    ``out (H, 2)`` of the dtype of ``u``.  The arithmetic of
    ``einsum("nk,nkc->nc", bary, st[prim])`` in that dtype, bit for bit.
    """
    one = np.ones(1, u.dtype)[0]
    for j in range(prim.shape[0]):
        p = prim[j]
        b1, b2 = u[j], v[j]
        b0 = one - b1 - b2
        for c in range(2):
            out[j, c] = b0 * face_st[p, 0, c] + b1 * face_st[p, 1, c] + b2 * face_st[p, 2, c]


#: UsdUVTexture wrap modes as the codes :func:`texture_bilinear` takes (anything else repeats).
WRAP_CODES = {"repeat": 0, "clamp": 1, "mirror": 2, "black": 3}


@numba.njit(nogil=True, cache=True)
def _wrap_index(i, n, mode):  # pragma: no cover - compiled
    """Texel index and 0/1 validity of integer coordinate ``i`` on an axis of ``n`` texels."""
    if mode == 1:
        return min(max(i, 0), n - 1), 1.0
    if mode == 2:
        m = i % (2 * n)
        return (m if m < n else 2 * n - 1 - m), 1.0
    if mode == 3:
        return min(max(i, 0), n - 1), (1.0 if 0 <= i < n else 0.0)
    return i % n, 1.0


@numba.njit(nogil=True, cache=True)
def texture_bilinear(tex, st, wrap_s, wrap_t, out):  # pragma: no cover - compiled
    """Bilinear lookup of ``tex (H, W, C)`` at ``st (N, 2)`` into ``out (N, C)`` float64.

    :func:`usd_shexp.capture.tracer.sample_texture` (USD ``t = 0`` is the bottom
    row; texel centres at half-integers; ``wrap_s, wrap_t``:
    :data:`WRAP_CODES`), with its arithmetic: the pixel coordinates in the
    dtype of ``st``, the weights in float64, the four taps summed in the order
    (x0, y0), (x0, y1), (x1, y0), (x1, y1); bit for bit.
    """
    h, w, channels = tex.shape
    k = np.empty(4, st.dtype)  # constants in the dtype of st, as numpy's scalar promotion has them
    k[0], k[1], k[2], k[3] = 1.0, 0.5, w, h
    one, half, wf, hf = k[0], k[1], k[2], k[3]
    for j in range(st.shape[0]):
        x = st[j, 0] * wf - half
        y = (one - st[j, 1]) * hf - half
        x0, y0 = np.int64(np.floor(x)), np.int64(np.floor(y))
        fx, fy = np.float64(x) - x0, np.float64(y) - y0
        for c in range(channels):
            out[j, c] = 0.0
        for dx in range(2):
            wx = fx if dx else 1.0 - fx
            xi, mx = _wrap_index(x0 + dx, w, wrap_s)
            for dy in range(2):
                wy = fy if dy else 1.0 - fy
                yi, my = _wrap_index(y0 + dy, h, wrap_t)
                weight = wx * wy * (mx * my)
                for c in range(channels):
                    out[j, c] = out[j, c] + tex[yi, xi, c] * weight


@numba.njit(nogil=True, cache=True)
def texel_means(rad, kk, out):  # pragma: no cover - compiled
    """``out[i] = float32(float64(sum_j rad[i kk + j]) / kk)``: each texel's mean of its ``kk`` sub-rays.

    ``rad (T kk, 3)`` float32, ``out (T, 3)`` float32; the sum in float32
    in the order ``j = 0 .. kk - 1``, as ``rad.reshape(T, kk, 3)`` summed by
    strided adds and divided in float64 would give it, bit for bit (:func:`usd_shexp.capture.raycast._texel_means`).
    """
    for i in range(out.shape[0]):
        base = i * kk
        for c in range(3):
            total = rad[base, c]
            for j in range(1, kk):
                total += rad[base + j, c]
            out[i, c] = np.float32(np.float64(total) / kk)
