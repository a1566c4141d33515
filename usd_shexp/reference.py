"""Ground-truth reflectance by exact quadrature over an environment's texels.

For a piecewise-constant environment (radiance L_t on texel t of solid
angle w_t, centre direction l_t)::

    E0(n, v, alpha) = sum_t L_t w_t D(n.h) V(n.v, n.l) max(n.l, 0)
    E1(n, v, alpha) = sum_t L_t w_t D(n.h) V(n.v, n.l) (1 - v.h)^5 max(n.l, 0)
    E = F0 E0 + (1 - F0) E1

with ``h = (v + l) / |v + l|``.  Only the dot products ``n.l`` and ``v.l``
are needed: ``|v + l|^2 = 2 + 2 v.l``, ``n.h = (n.v + n.l) / |v + l|`` and
``v.h = (1 + v.l) / |v + l|``; the loop over samples, texels and alphas is
the compiled :func:`usd_shexp.quadrature_kernel.texel_terms`.

The midpoint rule is exact for the piecewise-constant integral once the GGX
lobe spans several texels.  Sharper lobes (``alpha`` below
``RESOLVE_FACTOR`` texel widths) are integrated on texels subdivided k x k
(the same piecewise-constant function, finer quadrature cells), and lobes
sharper still by product Gauss-Legendre quadrature in half-vector space with
nearest-texel radiance (:func:`_sampled_terms`).
"""

from __future__ import annotations

import numpy as np

from .brdf import ggx_sample_half_vectors, schlick_weight, smith_v
from .environment import CUBE, Environment
from .probe import broadcast_inputs
from .sampling import tangent_frames

#: A lobe counts as resolved when ``alpha >= RESOLVE_FACTOR * texel angle``.
RESOLVE_FACTOR = 8.0
#: Largest texel split before sharp lobes switch to half-vector quadrature.
MAX_SUBDIVISION = 4
#: Gauss-Legendre nodes per dimension of that half-vector quadrature.
SHARP_NODES = 160
#: Below this alpha the quadrature runs in float64.
FLOAT32_ALPHA_MIN = 0.2


def _subdivided(env: Environment, k: int) -> Environment:
    """The same piecewise-constant radiance on texels split ``k x k``."""
    if k <= 1:
        return env
    if env.layout == CUBE:
        data = np.repeat(np.repeat(env.data, k, axis=1), k, axis=2)
    else:
        data = np.repeat(np.repeat(env.data, k, axis=0), k, axis=1)
    return Environment(data, env.layout, env.source)


def _subdivision(env: Environment, alpha: float) -> int:
    """Texel split factor that resolves a lobe of width ``alpha``."""
    texel_angle = np.sqrt(4.0 * np.pi / env.texel_count)
    return max(1, int(np.ceil(RESOLVE_FACTOR * texel_angle / max(alpha, 1e-6))))


def _quadrature_env(env: Environment, alpha_min: float) -> Environment:
    return _subdivided(env, min(_subdivision(env, alpha_min), MAX_SUBDIVISION))


def _sampled_terms(env: Environment, n, v, alpha, nodes: int = SHARP_NODES):
    """E0, E1 for sharp lobes by product Gauss-Legendre quadrature in half-vector space.

    With the GGX inverse CDF (pdf ``D n.h`` over h, ``dl = 4 v.h dh``) the
    integral becomes ``int L(l) 4 V n.l (v.h) / (n.h) (...) du1 du2`` over the
    unit square; ``L`` is read nearest-texel, i.e. the same piecewise-constant
    radiance the texel quadrature integrates.
    """
    g, w = np.polynomial.legendre.leggauss(nodes)
    u = 0.5 * (g + 1.0)
    wu = 0.5 * w
    u1, u2 = np.meshgrid(u, u, indexing="ij")
    wgt = (wu[:, None] * wu[None, :]).ravel()
    e0 = np.zeros((n.shape[0], 3))
    e1 = np.zeros_like(e0)
    for i in range(n.shape[0]):
        ni, vi, a = n[i], v[i], float(alpha[i])
        (t1,), (t2,) = tangent_frames(ni[None])
        hl = ggx_sample_half_vectors(u1.ravel(), u2.ravel(), max(a, 1e-6))
        h = hl[:, :1] * t1 + hl[:, 1:2] * t2 + hl[:, 2:] * ni
        vh = h @ vi
        l = 2.0 * vh[:, None] * h - vi
        nl = l @ ni
        nv = float(np.clip(ni @ vi, 1e-4, 1.0))
        ok = (nl > 0) & (vh > 0)
        nlc = np.where(ok, nl, 0.0)
        f = np.where(ok, 4.0 * smith_v(nv, nlc, a) * nlc * vh / hl[:, 2], 0.0) * wgt
        rad = env.lookup_nearest(l)
        e0[i] = f @ rad
        e1[i] = (f * schlick_weight(vh)) @ rad
    return e0, e1


def reflectance_terms_multi(env: Environment, n, v, alphas) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(E0, E1), ...]`` for each scalar in ``alphas``, sharing the geometry.

    ``n, v``: ``(N, 3)``; each E is ``(N, 3)`` float64.  The samples are
    spread over numba's threads (:mod:`usd_shexp.quadrature_kernel`).
    """
    n, v, _, _ = broadcast_inputs(n, v, 1.0, None)
    alphas = [float(a) for a in alphas]
    e0, e1 = _terms(env, n, v, alphas, min(alphas) if alphas else 1.0)
    return [(e0[i], e1[i]) for i in range(len(alphas))]


def _terms(env, n, v, alphas, alpha_min):
    from .quadrature_kernel import texel_terms  # numba (and the scipy it loads) only once needed

    quad = _quadrature_env(env, alpha_min)
    # float32 unless a sharp lobe needs float64 against the cancellation in
    # 1 - (n.h)^2 (1 - alpha^2).
    dtype = np.float32 if alpha_min >= FLOAT32_ALPHA_MIN else np.float64
    dirs = quad.texel_directions().astype(dtype)
    lw = (quad.radiance().astype(np.float64) * quad.solid_angles()[:, None]).astype(dtype)
    count = n.shape[0]
    n32, v32 = n.astype(dtype), v.astype(dtype)
    a2 = np.empty((len(alphas), count), dtype=dtype)
    for i, a in enumerate(alphas):
        a2[i] = np.asarray(a, dtype=np.float64) ** 2
    e0 = np.empty((len(alphas), count, 3))
    e1 = np.empty_like(e0)
    texel_terms(n32, v32, a2, dirs, lw, e0, e1)
    return e0, e1


def reflectance_terms(env: Environment, n, v, alpha) -> tuple[np.ndarray, np.ndarray]:
    """``(E0, E1)``, each ``(N, 3)`` float64, by exact quadrature.

    ``n, v``: ``(N, 3)`` unit vectors; ``alpha``: scalar or ``(N,)``.  Lobes
    too sharp for ``MAX_SUBDIVISION``-fold texel splitting go through
    :func:`_sampled_terms`.
    """
    n, v, alpha, _ = broadcast_inputs(n, v, alpha, None)
    e0 = np.zeros((n.shape[0], 3))
    e1 = np.zeros_like(e0)
    sharp = np.array([_subdivision(env, a) > MAX_SUBDIVISION for a in alpha], dtype=bool)
    if np.any(sharp):
        e0[sharp], e1[sharp] = _sampled_terms(env, n[sharp], v[sharp], alpha[sharp])
    if np.any(~sharp):
        al = alpha[~sharp]
        t0, t1 = _terms(env, n[~sharp], v[~sharp], [al], float(al.min()))
        e0[~sharp], e1[~sharp] = t0[0], t1[0]
    return e0, e1


def reflectance(env: Environment, n, v, alpha, f0=None) -> np.ndarray:
    """Ground-truth E0 (``f0`` None) or E = F0 E0 + (1 - F0) E1, ``(N, 3)``.

    ``n, v``: ``(N, 3)`` unit vectors (v toward the viewer); ``alpha``: scalar
    or ``(N,)`` GGX alpha; ``f0``: scalar, RGB or ``(N, 3)``.  The working
    set is a few per-texel arrays per thread, whatever ``N``.
    """
    n, v, alpha, f0 = broadcast_inputs(n, v, alpha, f0)
    e0, e1 = reflectance_terms(env, n, v, alpha)
    if f0 is None:
        return e0
    return f0 * e0 + (1.0 - f0) * e1
