"""GGX microfacet BRDF terms and the directional-albedo (DFG) table.

Formulas (method.md, "BRDF and the integrals to approximate"), with
``alpha`` the GGX width (perceptual roughness squared):

    D(h)  = alpha^2 / (pi ((n.h)^2 (alpha^2 - 1) + 1)^2)
    V     = 0.5 / ( n.l sqrt((n.v)^2 (1 - alpha^2) + alpha^2)
                  + n.v sqrt((n.l)^2 (1 - alpha^2) + alpha^2) )
    F     = F0 + (1 - F0) (1 - v.h)^5

With unit radiance the reflectance integrals become

    S(n.v, alpha) = int D V max(n.l, 0) dl                 (albedo, F = 1)
    B(n.v, alpha) = int D V (1 - v.h)^5 max(n.l, 0) dl     (Fresnel tail)

and Karis's split-sum LUT is (A, B) = (S - B, B).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Nodes of the DFG table: n.v on [0, 1] and sqrt(alpha) on [0, 1].
DFG_SIZE = 64
_MU_FLOOR = 1e-4


def ggx_d(n_dot_h: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """GGX normal distribution D(h) (1/sr); broadcasting arrays."""
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    t = n_dot_h * n_dot_h * (a2 - 1.0) + 1.0
    return a2 / (np.pi * t * t)


def smith_v(n_dot_v: np.ndarray, n_dot_l: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Height-correlated Smith visibility V = G / (4 n.l n.v); broadcasting arrays.

    Callers pass ``n.l, n.v >= 0``; the value is finite whenever
    ``alpha > 0`` or one of the cosines is positive.
    """
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    gv = n_dot_l * np.sqrt(n_dot_v * n_dot_v * (1.0 - a2) + a2)
    gl = n_dot_v * np.sqrt(n_dot_l * n_dot_l * (1.0 - a2) + a2)
    return 0.5 / np.maximum(gv + gl, 1e-300)


def schlick_weight(v_dot_h: np.ndarray) -> np.ndarray:
    """Schlick's Fresnel weight ``(1 - v.h)^5``."""
    w = 1.0 - np.clip(v_dot_h, 0.0, 1.0)
    w2 = w * w
    return w2 * w2 * w


def ggx_sample_half_vectors(u1: np.ndarray, u2: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """GGX half vectors in the local frame (n = +Z), pdf ``D(h) n.h`` over dh.

    Inverse CDF: ``cos^2 theta_h = (1 - u1) / (1 + (alpha^2 - 1) u1)``,
    ``phi = 2 pi u2``.  Broadcasting arrays; returns ``[..., 3]``.
    """
    a2 = np.asarray(alpha, dtype=np.float64) ** 2
    cos2 = (1.0 - u1) / (1.0 + (a2 - 1.0) * u1)
    cos_t = np.sqrt(np.clip(cos2, 0.0, 1.0))
    sin_t = np.sqrt(np.clip(1.0 - cos2, 0.0, 1.0))
    phi = 2.0 * np.pi * u2
    return np.stack(np.broadcast_arrays(sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t), axis=-1)


def _dfg_integrals(mu: np.ndarray, alpha: np.ndarray, nodes: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """S and B at matching ``mu``, ``alpha`` arrays ``[K]`` by product Gauss quadrature.

    Substituting the GGX inverse CDF (pdf ``D n.h`` over the half vector,
    ``dl = 4 v.h dh``) turns ``int D V n.l (...) dl`` into an integral of
    ``4 V n.l (v.h) / (n.h) (...)`` over the unit square (u1, u2); ``v`` lies
    in the xz-plane, so the u2 integral is symmetric and taken over [0, 1/2].
    Gauss-Legendre nodes in both variables.
    """
    g, w = np.polynomial.legendre.leggauss(nodes)
    u = 0.5 * (g + 1.0)
    wu = 0.5 * w
    u1 = u[:, None]
    u2 = 0.5 * u[None, :]
    wgt = (wu[:, None] * (0.5 * wu)[None, :]) * 2.0  # x2: the mirrored half of u2
    mu = np.maximum(np.asarray(mu, dtype=np.float64), _MU_FLOOR)
    alpha = np.maximum(np.asarray(alpha, dtype=np.float64), 1e-4)
    s_out = np.empty(mu.shape)
    b_out = np.empty(mu.shape)
    for a in np.unique(alpha):  # the half vectors depend on alpha only
        sel = np.flatnonzero(alpha == a)
        h = ggx_sample_half_vectors(u1, u2, a)  # (nodes, nodes, 3)
        m = mu[sel][:, None, None]
        vh = np.sqrt(1.0 - m * m) * h[None, ..., 0] + m * h[None, ..., 2]
        nl = 2.0 * vh * h[None, ..., 2] - m
        ok = (nl > 0) & (vh > 0)
        nlc = np.where(ok, nl, 0.0)
        f = np.where(ok, 4.0 * smith_v(m, nlc, a) * nlc * vh / h[None, ..., 2], 0.0) * wgt
        s_out[sel] = f.sum(axis=(1, 2))
        b_out[sel] = (f * schlick_weight(vh)).sum(axis=(1, 2))
    return s_out, b_out


class DFGTable:
    """Tabulated S(n.v, alpha) and B(n.v, alpha) with bilinear lookup.

    Nodes: ``n.v = i / (N-1)`` and ``sqrt(alpha) = j / (N-1)``, ``N = DFG_SIZE``
    (the split-sum LUT's usual parameterisation by perceptual roughness).
    Built once per process (about a second) and shared.
    """

    def __init__(self, size: int = DFG_SIZE, nodes: int = 96):
        self.size = size
        grid = np.linspace(0.0, 1.0, size)
        mu, r = np.meshgrid(grid, grid, indexing="ij")
        s, b = _dfg_integrals(mu.ravel(), (r * r).ravel(), nodes)
        self.s = s.reshape(size, size)
        self.b = b.reshape(size, size)

    def _lookup(self, table: np.ndarray, n_dot_v, alpha) -> np.ndarray:
        n = self.size - 1
        x = np.clip(np.asarray(n_dot_v, dtype=np.float64), 0.0, 1.0) * n
        y = np.sqrt(np.clip(np.asarray(alpha, dtype=np.float64), 0.0, 1.0)) * n
        x0 = np.minimum(np.floor(x).astype(np.int64), n - 1)
        y0 = np.minimum(np.floor(y).astype(np.int64), n - 1)
        fx, fy = x - x0, y - y0
        t00, t10 = table[x0, y0], table[x0 + 1, y0]
        t01, t11 = table[x0, y0 + 1], table[x0 + 1, y0 + 1]
        return (t00 * (1 - fx) + t10 * fx) * (1 - fy) + (t01 * (1 - fx) + t11 * fx) * fy

    def albedo(self, n_dot_v, alpha) -> np.ndarray:
        """S(n.v, alpha): directional albedo with F = 1."""
        return self._lookup(self.s, n_dot_v, alpha)

    def tail(self, n_dot_v, alpha) -> np.ndarray:
        """B(n.v, alpha): the Fresnel-tail integral (the split-sum bias)."""
        return self._lookup(self.b, n_dot_v, alpha)

    def scale_bias(self, n_dot_v, alpha) -> tuple[np.ndarray, np.ndarray]:
        """Karis's split-sum (A, B) = (S - B, B)."""
        s, b = self.albedo(n_dot_v, alpha), self.tail(n_dot_v, alpha)
        return s - b, b


@lru_cache(maxsize=1)
def dfg_table() -> DFGTable:
    """The process-wide DFG table."""
    return DFGTable()
