"""The per-ray part of a capture's shading, compiled: one pass over the primary rays.

For a ray ``i`` of direction ``d_i`` that hits triangle ``p`` at barycentrics
``(u, v)`` (:class:`usd_shexp.raycast.CaptureRenderer`)::

    side   = 1 if n_p . d_i > 0 else 0          (the ray sees the back side)
    c_k    = corner_sample[p, k] + side * S      (k = 0, 1, 2; S samples per side)
    E_i    = (1 - u - v) E[c_0] + u E[c_1] + v E[c_2]
    L_i    = L_e[p] + rho[p] (E_i / pi)

and a ray that escapes (``p < 0``) takes ``sky_i``.  All in float32, in the
order of the numpy expressions this replaces (``einsum("nk,nkc->nc", bary,
E[c])`` and ``L_e + rho * (E * float32(1 / pi))``), without fast-math, so the
values are bit-identical to them.  ``rho[p]`` is the face's constant albedo;
the caller redoes textured faces from ``E_i``.  One pass instead of numpy's
gathers of ``(H, 3, 3)`` temporaries and masked copies.  Compiled by numba
on first use and cached on disk (``cache=True``).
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
    """Texture coordinates at hits: ``out[j] = (1 - u - v) st[p, 0] + u st[p, 1] + v st[p, 2]``, float32.

    ``prim (H,)``, ``u, v (H,)`` float32, ``face_st (T, 3, 2)`` float32 corner
    coordinates; ``out (H, 2)``.  The arithmetic of ``einsum("nk,nkc->nc",
    bary, st[prim])``, bit for bit.
    """
    one = np.float32(1.0)
    for j in range(prim.shape[0]):
        p = prim[j]
        b1, b2 = u[j], v[j]
        b0 = one - b1 - b2
        for c in range(2):
            out[j, c] = b0 * face_st[p, 0, c] + b1 * face_st[p, 1, c] + b2 * face_st[p, 2, c]
