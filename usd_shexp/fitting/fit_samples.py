"""The fit's sample set and the quadrature weights of its exact targets (probe-independent).

:func:`fit_samples` draws the ``(n, v, alpha)`` samples of
:mod:`usd_shexp.fit` (its module docstring gives the distributions) and
:func:`target_weights` the dense ``W0, W1`` tables of their targets, which
:class:`usd_shexp.fitting.target_tables.TargetTables` keeps without their zeros.
"""

from __future__ import annotations

import numpy as np

from usd_shexp.envmap import cubemap
from usd_shexp.model.brdf import ggx_d, schlick_weight, smith_v
from usd_shexp.model.sampling import tangent_frames


def fit_samples(count: int, alpha_range: tuple[float, float], seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stratified fit samples ``n (M,3)``, ``v (M,3)``, ``alpha (M,)``."""
    rng = np.random.default_rng(seed)
    u = (np.arange(count)[:, None] + rng.random((count, 5))) / count
    for j in range(5):  # independent stratified permutations per dimension
        u[:, j] = u[rng.permutation(count), j]
    z = 1.0 - 2.0 * u[:, 0]
    phi = 2.0 * np.pi * u[:, 1]
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    n = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)
    # Cosine-distributed v about n: n.v = sqrt(u), azimuth uniform.
    mu = np.sqrt(u[:, 2])
    psi = 2.0 * np.pi * u[:, 3]
    t1, t2 = tangent_frames(n)
    st = np.sqrt(np.maximum(0.0, 1.0 - mu * mu))
    v = mu[:, None] * n + st[:, None] * (np.cos(psi)[:, None] * t1 + np.sin(psi)[:, None] * t2)
    lo, hi = np.sqrt(alpha_range[0]), np.sqrt(alpha_range[1])
    alpha = (lo + (hi - lo) * u[:, 4]) ** 2
    return n, v, alpha


def target_weights(n, v, alpha, face_size: int, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature weights ``W0, W1`` (``M x 6F^2``, float32) on a cube grid.

    ``W0[s, t] = w_t D V max(n.l, 0)`` and ``W1 = W0 (1 - v.h)^5`` at texel
    centre ``l_t`` (the integrand of :mod:`usd_shexp.baselines.reference`).
    """
    dirs = cubemap.texel_directions(face_size).reshape(-1, 3)
    omega = cubemap.texel_solid_angles(face_size).reshape(-1)
    count = n.shape[0]
    w0 = np.empty((count, dirs.shape[0]), dtype=np.float32)
    w1 = np.empty_like(w0)
    for start in range(0, count, chunk):
        sl = slice(start, start + chunk)
        nl = n[sl] @ dirs.T
        vl = v[sl] @ dirs.T
        nv = np.clip(np.sum(n[sl] * v[sl], axis=-1), 0.0, 1.0)[:, None]
        a = alpha[sl, None]
        inv_len = 1.0 / np.sqrt(np.maximum(2.0 + 2.0 * vl, 1e-12))
        nlc = np.maximum(nl, 0.0)
        w = ggx_d((nv + nl) * inv_len, a) * smith_v(nv, nlc, a) * nlc * omega
        w0[sl] = w
        w1[sl] = w * schlick_weight((1.0 + vl) * inv_len)
    return w0, w1
