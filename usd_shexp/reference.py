"""Ground-truth reflectance by exact quadrature over an environment's texels.

For a piecewise-constant environment (radiance L_t on texel t of solid
angle w_t, centre direction l_t)::

    E0(n, v, alpha) = sum_t L_t w_t D(n.h) V(n.v, n.l) max(n.l, 0)
    E1(n, v, alpha) = sum_t L_t w_t D(n.h) V(n.v, n.l) (1 - v.h)^5 max(n.l, 0)
    E = F0 E0 + (1 - F0) E1

with ``h = (v + l) / |v + l|``.  Only the dot products ``n.l`` and ``v.l``
are needed: ``|v + l|^2 = 2 + 2 v.l``, ``n.h = (n.v + n.l) / |v + l|`` and
``v.h = (1 + v.l) / |v + l|``, so each chunk of samples costs two matrix
products with the texel directions plus element-wise BRDF terms.

The midpoint rule is exact for the piecewise-constant integral once the GGX
lobe spans several texels.  Sharper lobes (``alpha`` below
``RESOLVE_FACTOR`` texel widths) are integrated on texels subdivided k x k
(the same piecewise-constant function, finer quadrature cells).
"""

from __future__ import annotations

import numpy as np

from .brdf import ggx_d, schlick_weight, smith_v
from .environment import CUBE, Environment
from .probe import broadcast_inputs

#: A lobe counts as resolved when ``alpha >= RESOLVE_FACTOR * texel angle``.
RESOLVE_FACTOR = 12.0
#: Working-set bound: samples x texels per chunk.
CHUNK_ELEMENTS = 4_000_000


def _subdivided(env: Environment, k: int) -> Environment:
    """The same piecewise-constant radiance on texels split ``k x k``."""
    if k <= 1:
        return env
    if env.layout == CUBE:
        data = np.repeat(np.repeat(env.data, k, axis=1), k, axis=2)
    else:
        data = np.repeat(np.repeat(env.data, k, axis=0), k, axis=1)
    return Environment(data, env.layout, env.source)


def _quadrature_env(env: Environment, alpha_min: float) -> Environment:
    texel_angle = np.sqrt(4.0 * np.pi / env.texel_count)
    k = int(np.ceil(RESOLVE_FACTOR * texel_angle / max(alpha_min, 1e-4)))
    return _subdivided(env, min(max(k, 1), 64))


def reflectance_terms(env: Environment, n, v, alpha) -> tuple[np.ndarray, np.ndarray]:
    """``(E0, E1)``, each ``(N, 3)`` float64, by exact quadrature.

    ``n, v``: ``(N, 3)`` unit vectors; ``alpha``: scalar or ``(N,)``.
    """
    n, v, alpha, _ = broadcast_inputs(n, v, alpha, None)
    quad = _quadrature_env(env, float(alpha.min()) if alpha.size else 1.0)
    dirs = quad.texel_directions()
    lw = quad.radiance().astype(np.float64) * quad.solid_angles()[:, None]  # (T, 3)
    nv_all = np.clip(np.sum(n * v, axis=-1), 0.0, 1.0)
    count = n.shape[0]
    e0 = np.zeros((count, 3))
    e1 = np.zeros((count, 3))
    chunk = max(1, CHUNK_ELEMENTS // dirs.shape[0])
    for start in range(0, count, chunk):
        sl = slice(start, min(start + chunk, count))
        nl = n[sl] @ dirs.T  # (c, T)
        vl = v[sl] @ dirs.T
        nv = nv_all[sl, None]
        a = alpha[sl, None]
        inv_len = 1.0 / np.sqrt(np.maximum(2.0 + 2.0 * vl, 1e-12))
        nh = (nv + nl) * inv_len
        vh = (1.0 + vl) * inv_len
        nlc = np.maximum(nl, 0.0)
        w = np.where(nl > 0, ggx_d(nh, a) * smith_v(nv, nlc, a) * nlc, 0.0)
        e0[sl] = w @ lw
        e1[sl] = (w * schlick_weight(vh)) @ lw
    return e0, e1


def reflectance(env: Environment, n, v, alpha, f0=None) -> np.ndarray:
    """Ground-truth E0 (``f0`` None) or E = F0 E0 + (1 - F0) E1, ``(N, 3)``.

    ``n, v``: ``(N, 3)`` unit vectors (v toward the viewer); ``alpha``: scalar
    or ``(N,)`` GGX alpha; ``f0``: scalar, RGB or ``(N, 3)``.  Memory is
    bounded by chunking the samples (``CHUNK_ELEMENTS``).
    """
    n, v, alpha, f0 = broadcast_inputs(n, v, alpha, f0)
    e0, e1 = reflectance_terms(env, n, v, alpha)
    if f0 is None:
        return e0
    return f0 * e0 + (1.0 - f0) * e1
