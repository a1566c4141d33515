"""The SHE fit: stochastic least squares in log space, then a linear-space refinement.

Probe-independent set-up (:class:`Fitter`, built once and shared by every
probe with the same settings):

* ``M`` fit samples ``(n, v, alpha)``: ``n`` uniform on the sphere, ``v``
  cosine-distributed about ``n`` (the distribution of ``n.v`` over the pixels
  of an orthographically viewed sphere, ``p(n.v) = 2 n.v``), and
  ``sqrt(alpha)`` uniform over the fitted range (continuous roughness);
  stratified and drawn from ``numpy.random.default_rng(seed)``.
* the design matrix ``A`` (``M x K``, ``K = (Lp+1)^2 + (Lq+1)^2 - 1``, see
  :func:`usd_shexp.probe.design_matrix`) and its least-squares solver,
  shared by the three colour channels;
* target quadrature weights on a cube grid of face ``target_face``:
  ``W0[s, t] = w_t D V max(n.l, 0)`` and ``W1[s, t] = W0[s, t] (1 - v.h)^5``
  (:mod:`usd_shexp.reference` with the environment replaced by unit texels),
  so that the exact targets of a probe are two matrix products,
  ``E0 = W0 L`` and ``E1 = W1 L`` for the capture's texel radiance ``L``.

Per probe:

1. log fit: ``c = argmin |A c - log max(E0, floor)|^2`` per channel, with
   ``floor = FLOOR_FRACTION * mean radiance`` so black texels never give -inf;
2. refinement (Levenberg-Marquardt, ``refine_steps`` iterations) of the
   linear-space error that the QA protocol measures.  For materials ``m``
   (dielectric F0 = 0.04 and gold by default) the rendered reflectance is
   ``k_m E0_hat`` with ``k_m = F0_m + (1 - F0_m) B/S``, against the truth
   ``E_m = F0_m E0 + (1 - F0_m) E1``.  Minimising
   ``sum_m lambda_m (k_m E0_hat - E_m)^2`` per sample equals minimising
   ``(sum_m lambda_m k_m^2) (E0_hat - x*)^2`` with
   ``x* = sum_m lambda_m k_m E_m / sum_m lambda_m k_m^2``; ``lambda_m`` is
   ``1 / mean(E_m^2)`` so each material counts alike.  This removes the dark
   (Jensen) bias of the log fit and lets E0_hat absorb the error of the
   Fresnel-tail approximation where the viewer sees it.

An environment whose mean radiance is zero (a closed dark room) fits to the
*dark probe*: ``E0_hat = DARK_E0`` everywhere, with a warning.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from . import cubemap
from .brdf import dfg_table, ggx_d, schlick_weight, smith_v
from .environment import CUBE, Environment
from .probe import ShExpProbe, design_matrix, reflect_frame
from .sh import num_coefficients

#: Target floor as a fraction of the capture's mean radiance (max over channels).
FLOOR_FRACTION = 1e-4
#: Reconstruction level of the dark probe: 2^-20 (about 1e-6).
DARK_E0 = 2.0 ** -20
#: Materials the refinement balances: name -> RGB F0 (method.md's QA set).
DEFAULT_MATERIALS = {"dielectric": (0.04, 0.04, 0.04), "gold": (1.0, 0.766, 0.336)}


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
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n, t1)
    st = np.sqrt(np.maximum(0.0, 1.0 - mu * mu))
    v = mu[:, None] * n + st[:, None] * (np.cos(psi)[:, None] * t1 + np.sin(psi)[:, None] * t2)
    lo, hi = np.sqrt(alpha_range[0]), np.sqrt(alpha_range[1])
    alpha = (lo + (hi - lo) * u[:, 4]) ** 2
    return n, v, alpha


def target_weights(n, v, alpha, face_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature weights ``W0, W1`` (``M x 6F^2``, float32) on a cube grid."""
    dirs = cubemap.texel_directions(face_size).reshape(-1, 3)
    omega = cubemap.texel_solid_angles(face_size).reshape(-1)
    nl = n @ dirs.T
    vl = v @ dirs.T
    nv = np.clip(np.sum(n * v, axis=-1), 0.0, 1.0)[:, None]
    a = alpha[:, None]
    inv_len = 1.0 / np.sqrt(np.maximum(2.0 + 2.0 * vl, 1e-12))
    nh = (nv + nl) * inv_len
    vh = (1.0 + vl) * inv_len
    nlc = np.maximum(nl, 0.0)
    w0 = np.where(nl > 0, ggx_d(nh, a) * smith_v(nv, nlc, a) * nlc, 0.0) * omega
    return w0.astype(np.float32), (w0 * schlick_weight(vh)).astype(np.float32)


@dataclass(frozen=True)
class FitSettings:
    p_degree: int = 4
    q_degree: int = 2
    alpha_range: tuple[float, float] = (0.25, 1.0)
    samples: int = 2048
    seed: int = 0
    target_face: int = 32
    refine_steps: int = 8
    reweight: int = 3
    reweight_power: float = 0.5
    alpha_bins: int = 6


class Fitter:
    """Fits probes with shared, probe-independent tables (see module docstring)."""

    def __init__(self, settings: FitSettings | None = None, materials: dict | None = None, **kwargs):
        settings = settings or FitSettings(**kwargs)
        lo, hi = settings.alpha_range
        if not (0.0 < lo < hi <= 1.0):
            raise ValueError(f"alpha_range must satisfy 0 < lo < hi <= 1, got {settings.alpha_range}")
        if settings.samples < 4 * (num_coefficients(settings.p_degree) + num_coefficients(settings.q_degree)):
            raise ValueError(f"samples={settings.samples} is too few for degrees {settings.p_degree}/{settings.q_degree}")
        self.settings = settings
        self.n, self.v, self.alpha = fit_samples(settings.samples, settings.alpha_range, settings.seed)
        r, h, nv = reflect_frame(self.n, self.v)
        self.design = design_matrix(r, h, self.alpha, settings.p_degree, settings.q_degree)
        self._q, self._r = np.linalg.qr(self.design)
        self.w0, self.w1 = target_weights(self.n, self.v, self.alpha, settings.target_face)
        table = dfg_table()
        self.albedo = table.albedo(nv, self.alpha)  # S(n.v, alpha)
        self.scale, self.bias = table.scale_bias(nv, self.alpha)  # A, B
        self.f0 = np.array(list((materials or DEFAULT_MATERIALS).values()), dtype=np.float64)  # (m, 3)
        self.n_p = num_coefficients(settings.p_degree)
        lo_r, hi_r = np.sqrt(settings.alpha_range[0]), np.sqrt(settings.alpha_range[1])
        self.alpha_bin = np.minimum(
            ((np.sqrt(self.alpha) - lo_r) / (hi_r - lo_r) * settings.alpha_bins).astype(np.int64), settings.alpha_bins - 1
        )

    # -- targets --------------------------------------------------------------
    def capture_radiance(self, env: Environment) -> np.ndarray:
        """The capture's texel radiance on the target grid, ``(6F^2, 3)``."""
        face = self.settings.target_face
        if env.layout == CUBE and env.shape[1] == face:
            return env.radiance()
        return env.to_cube(face).radiance()

    def targets(self, env: Environment) -> tuple[np.ndarray, np.ndarray]:
        """Exact-quadrature ``E0, E1`` at the fit samples, ``(M, 3)`` each."""
        lrad = self.capture_radiance(env)
        return (self.w0 @ lrad).astype(np.float64), (self.w1 @ lrad).astype(np.float64)

    # -- solve ----------------------------------------------------------------
    def _log_fit(self, log_t: np.ndarray) -> np.ndarray:
        return np.linalg.solve(self._r, self._q.T @ log_t)

    def _refine(self, coeffs: np.ndarray, e0: np.ndarray, e1: np.ndarray) -> np.ndarray:
        """Levenberg-Marquardt on the stacked linear-space residuals of all materials.

        Residual of material m at sample s, channel c::

            sqrt(w_ms) ((F0_m A_s + B_s) exp(a_s.x) - E_ms)

        ``tau = B/S``.  The weights ``w`` are re-estimated ``reweight`` times
        as ``1 / MSE`` of the current fit within the sample's (material,
        alpha-bin) cell: iteratively reweighted least squares for the sum of
        log-MSEs, i.e. the geometric mean of per-case errors that the QA
        protocol reports, so no roughness or material is sacrificed to another.
        """
        s = self.settings
        e_m = self.f0[:, None, :] * e0[None] + (1.0 - self.f0[:, None, :]) * e1[None]  # (m, M, 3)
        a = self.design
        bins = self.alpha_bin
        nb = bins.max() + 1
        out = coeffs.copy()
        for c in range(3):
            x = out[:, c]
            f0 = self.f0[:, c][:, None]  # (m, 1)
            k = f0 * self.scale[None, :] + self.bias[None, :]  # (m, M): E_hat = (F0 A + B) exp(a.x)
            target = e_m[:, :, c]
            w = 1.0 / np.maximum(np.mean(target * target, axis=1, keepdims=True), 1e-30) * np.ones_like(target)
            for _ in range(s.reweight + 1):
                x = self._lm(a, k, target, w, x)
                err = (k * np.exp(np.minimum(a @ x, 80.0))[None] - target) ** 2
                cell = np.stack([np.bincount(bins, err[m], nb) / np.maximum(np.bincount(bins, None, nb), 1) for m in range(err.shape[0])])
                floor = 1e-6 * np.mean(target * target, axis=1, keepdims=True) + 1e-30
                w = np.maximum(cell, floor)[:, bins] ** -s.reweight_power
            out[:, c] = x
        return out

    def _lm(self, a, k, target, w, x):
        """Levenberg-Marquardt for ``sum w (k exp(a.x) - target)^2`` over x."""
        sw = np.sqrt(w)
        def cost_of(x):
            return np.sum(w * (k * np.exp(np.minimum(a @ x, 80.0))[None] - target) ** 2)
        cost = cost_of(x)
        mu = 1e-3
        for _ in range(self.settings.refine_steps):
            pred = np.exp(np.minimum(a @ x, 80.0))
            res = (sw * (k * pred[None] - target)).ravel()
            jac = ((sw * k * pred[None])[:, :, None] * a[None]).reshape(-1, a.shape[1])
            jtj = jac.T @ jac
            g = jac.T @ res
            improved = False
            while mu <= 1e8:
                step = np.linalg.solve(jtj + mu * np.diag(np.diag(jtj) + 1e-12), -g)
                tcost = cost_of(x + step)
                if tcost < cost:
                    x, cost, mu, improved = x + step, tcost, max(mu * 0.3, 1e-7), True
                    break
                mu *= 10.0
            if not improved:
                break
        return x

    def fit(self, env: Environment) -> ShExpProbe:
        """Fit one probe to ``env``."""
        return self.fit_targets(*self.targets(env), mean_radiance=env.mean_radiance(), source=env.source)

    def fit_targets(self, e0: np.ndarray, e1: np.ndarray, mean_radiance: np.ndarray, source=None) -> ShExpProbe:
        """Fit from precomputed targets ``E0, E1`` ``(M, 3)``."""
        s = self.settings
        level = float(np.max(mean_radiance))
        if not np.isfinite(level) or level <= 0.0:
            warnings.warn(f"{source or 'environment'}: environment is black; fitted to the dark probe", stacklevel=2)
            coeffs = np.zeros((self.design.shape[1], 3))
            coeffs[0] = np.log(DARK_E0) * np.sqrt(4.0 * np.pi)  # exp(p_0 Y_0) = DARK_E0
            return self._probe(coeffs, 0.0)
        floor = FLOOR_FRACTION * level
        coeffs = self._log_fit(np.log(np.maximum(e0, floor) / self.albedo[:, None]))
        coeffs = self._refine(coeffs, np.maximum(e0, floor), np.maximum(e1, 0.0))
        pred = np.exp(self.design @ coeffs) * self.albedo[:, None]
        err = float(np.sqrt(np.mean((pred - e0) ** 2) / max(np.mean(e0 * e0), 1e-30)))
        if not np.all(np.isfinite(coeffs)):
            raise FloatingPointError(f"{source or 'environment'}: SHE fit produced non-finite coefficients")
        return self._probe(coeffs, err)

    def _probe(self, coeffs: np.ndarray, err: float) -> ShExpProbe:
        s = self.settings
        return ShExpProbe(
            p=coeffs[: self.n_p],
            q=coeffs[self.n_p :],
            p_degree=s.p_degree,
            q_degree=s.q_degree,
            alpha_range=s.alpha_range,
            samples=s.samples,
            seed=s.seed,
            fit_error=err,
        )


_FITTERS: dict[FitSettings, Fitter] = {}


def get_fitter(settings: FitSettings) -> Fitter:
    """A process-wide cached :class:`Fitter` for ``settings``."""
    if settings not in _FITTERS:
        _FITTERS[settings] = Fitter(settings)
    return _FITTERS[settings]


def fit(env: Environment, p_degree: int = 4, q_degree: int = 2, alpha_range=(0.25, 1.0), seed: int = 0, **kwargs) -> ShExpProbe:
    """Fit SHE coefficients to ``env`` (see the module docstring).

    Extra keywords: ``samples``, ``target_face``, ``refine_steps`` (:class:`FitSettings`).
    The probe-independent tables are cached per settings, so fitting many
    probes with the same settings pays for them once.
    """
    settings = FitSettings(p_degree, q_degree, (float(alpha_range[0]), float(alpha_range[1])), seed=seed, **kwargs)
    return get_fitter(settings).fit(env)
