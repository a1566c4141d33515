"""Ground-truth reflectance by exact quadrature over an environment's texels.

For a piecewise-constant environment (radiance L_t on texel t of solid
angle w_t, centre direction l_t)::

    E0(n, v, alpha) = sum_t L_t w_t D(n.h) V(n.v, n.l) max(n.l, 0)
    E1(n, v, alpha) = sum_t L_t w_t D(n.h) V(n.v, n.l) (1 - v.h)^5 max(n.l, 0)
    E = F0 E0 + (1 - F0) E1

with ``h = (v + l) / |v + l|``.  Only the dot products ``n.l`` and ``v.l``
are needed: ``|v + l|^2 = 2 + 2 v.l``, ``n.h = (n.v + n.l) / |v + l|`` and
``v.h = (1 + v.l) / |v + l|``; the loop over samples, texels and alphas is
the compiled :func:`usd_shexp.baselines.quadrature_kernel.texel_terms_multi`, which
serves many environments on one texel grid at once
(:func:`reflectance_terms_batch`: the weights are computed once for all).

The midpoint rule is exact for the piecewise-constant integral once the GGX
lobe spans several texels.  Sharper lobes (``alpha`` below
``RESOLVE_FACTOR`` texel widths) are integrated on texels subdivided k x k
(the same piecewise-constant function, finer quadrature cells), and lobes
sharper still by product Gauss-Legendre quadrature in half-vector space with
nearest-texel radiance (:func:`_sampled_terms`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from usd_shexp.model.brdf import ggx_sample_half_vectors, schlick_weight, smith_v
from usd_shexp.envmap.environment import CUBE, Environment
from usd_shexp.model.probe import broadcast_inputs
from usd_shexp.model.sampling import tangent_frames

#: A lobe counts as resolved when ``alpha >= RESOLVE_FACTOR * texel angle``.
RESOLVE_FACTOR = 8.0
#: Largest texel split before sharp lobes switch to half-vector quadrature.
MAX_SUBDIVISION = 4
#: Gauss-Legendre nodes per dimension of that half-vector quadrature.
SHARP_NODES = 160
#: Below this alpha the quadrature runs in float64.
FLOAT32_ALPHA_MIN = 0.2
#: Rows of a texel block (:func:`texel_order`).
TILE = 8
#: Environments per call of the compiled quadrature (bounds its memory).
BATCH_ENVS = 32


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


def quadrature_key(env: Environment, alpha: float) -> tuple[int, bool]:
    """What fixes the quadrature of a sample at ``alpha`` over ``env``: the texel split and the float64 switch.
    Samples of one batch (:func:`reflectance_terms_batch`) whose keys are equal get the values each would get
    alone; a batch's split and precision follow its smallest alpha."""
    return min(_subdivision(env, alpha), MAX_SUBDIVISION), bool(alpha < FLOAT32_ALPHA_MIN)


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
    spread over numba's threads (:mod:`usd_shexp.baselines.quadrature_kernel`).
    """
    (terms,) = reflectance_terms_batch([env], n, v, alphas)
    return terms


def reflectance_terms_batch(envs, n, v, alphas) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """:func:`reflectance_terms_multi` of every environment of ``envs``: one list per environment.

    Environments of one layout and shape (the reference lat-longs of many
    captures) share the quadrature weights, which are computed once for all
    of them (:func:`usd_shexp.baselines.quadrature_kernel.texel_terms_multi`); each
    environment's values are bit-identical to those of a call with it alone.  An entry of
    ``alphas`` may be an ``(N,)`` array: one alpha per sample.
    """
    n, v, _, _ = broadcast_inputs(n, v, 1.0, None)
    alphas = [np.asarray(a, np.float64) if np.ndim(a) else float(a) for a in alphas]  # scalars or (N,) per sample
    envs = list(envs)
    out = [None] * len(envs)
    groups: dict = {}
    for i, env in enumerate(envs):
        groups.setdefault((env.layout, env.shape), []).append(i)
    for members in groups.values():
        for start in range(0, len(members), BATCH_ENVS):
            part = members[start : start + BATCH_ENVS]
            e0, e1 = _batch_terms([envs[i] for i in part], n, v, alphas,
                                  min(float(np.min(a)) for a in alphas) if alphas else 1.0)
            for j, i in enumerate(part):
                out[i] = [(e0[j, k], e1[j, k]) for k in range(len(alphas))]
    return out


@lru_cache(maxsize=16)
def texel_order(layout: str, shape: tuple[int, ...]) -> np.ndarray:
    """A permutation of the flattened texels ``(T,)`` that makes every
    :data:`usd_shexp.baselines.quadrature_kernel.BLOCK` consecutive texels a compact patch
    (``TILE`` rows x ``BLOCK / TILE`` columns of a lat-long or of one cube face), so
    that a block below a sample's horizon can be skipped whole."""
    from usd_shexp.baselines.quadrature_kernel import BLOCK  # numba: loaded with the first quadrature

    grid = (1,) + tuple(shape) if layout != CUBE else tuple(shape)
    face, row, col = np.meshgrid(*(np.arange(s) for s in grid), indexing="ij")
    rows, cols = min(TILE, grid[1]), max(1, BLOCK // min(TILE, grid[1]))
    keys = (col % cols, row % rows, col // cols, row // rows, face)
    return np.lexsort(tuple(k.ravel() for k in keys))


def _terms(env, n, v, alphas, alpha_min):
    """E0, E1 ``(A, N, 3)`` of ``env`` at per-sample alphas ``alphas`` (``A`` scalars or ``(N,)`` arrays)."""
    e0, e1 = _batch_terms([env], n, v, alphas, alpha_min)
    return e0[0], e1[0]


def _batch_terms(envs, n, v, alphas, alpha_min):
    """E0, E1 ``(C, A, N, 3)`` of the environments ``envs`` (one layout and shape) at per-sample
    alphas ``alphas`` (``A`` scalars or ``(N,)`` arrays)."""
    from usd_shexp.baselines.quadrature_kernel import (  # numba (and the scipy it loads) only once needed
        texel_terms_multi,
    )

    quads = [_quadrature_env(env, alpha_min) for env in envs]
    # float32 unless a sharp lobe needs float64 against the cancellation in
    # 1 - (n.h)^2 (1 - alpha^2).
    dtype = np.float32 if alpha_min >= FLOAT32_ALPHA_MIN else np.float64
    order = texel_order(quads[0].layout, quads[0].shape)
    dirs = np.ascontiguousarray(quads[0].texel_directions()[order], dtype=dtype)
    omega = quads[0].solid_angles()[order, None]
    lw = np.empty((len(quads), 3, order.size), dtype=dtype)
    for i, quad in enumerate(quads):
        lw[i] = (quad.radiance()[order].astype(np.float64) * omega).T
    count = n.shape[0]
    n32, v32 = n.astype(dtype), v.astype(dtype)
    a2 = np.empty((len(alphas), count), dtype=dtype)
    for i, a in enumerate(alphas):
        a2[i] = np.asarray(a, dtype=np.float64) ** 2
    e0 = np.empty((len(quads), len(alphas), count, 3))
    e1 = np.empty_like(e0)
    texel_terms_multi(n32, v32, a2, dirs, lw, e0, e1)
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
