"""The SHE fit: stochastic least squares in log space, then a linear-space refinement.

Probe-independent set-up (:class:`Fitter`, built once and shared by every
probe with the same settings):

* ``M`` fit samples ``(n, v, alpha)``: ``n`` uniform on the sphere, ``v``
  cosine-distributed about ``n`` (the distribution of ``n.v`` over the pixels
  of an orthographically viewed sphere, ``p(n.v) = 2 n.v``), and
  ``sqrt(alpha)`` uniform over the fitted range (continuous roughness);
  stratified and drawn from ``numpy.random.default_rng(seed)``.
* the design matrix ``A`` (``M x K``, ``K = (Lp+1)^2 + (Lq+1)^2 - 1``, see
  :func:`usd_shexp.model.probe.design_matrix`) and its least-squares solver,
  shared by the three colour channels, and the tail factor's design ``Bt``
  (``M x (Lt+1)^2``, :func:`usd_shexp.model.probe.tail_matrix`);
* target quadrature weights on a cube grid of face ``target_face``:
  ``W0[s, t] = w_t D V max(n.l, 0)`` and ``W1[s, t] = W0[s, t] (1 - v.h)^5``
  (:mod:`usd_shexp.baselines.reference` with the environment replaced by unit texels),
  so that the exact targets of a probe are two matrix products,
  ``E0 = W0 L`` and ``E1 = W1 L`` for the capture's texel radiance ``L``
  (held without their exact zeros, grouped by the samples' normals:
  :class:`usd_shexp.fitting.target_tables.TargetTables`).

Per batch of probes (:meth:`Fitter.fit_many`; every probe-and-channel pair
is an independent problem solved side by side):

0. probe lights: up to ``lights`` peaks of each capture are split off as
   disc lights (:mod:`usd_shexp.model.probe_lights`); the steps below fit the
   residual capture.  A lat-long capture is reduced once to the working cube
   (:meth:`FitSettings.working_face`, face 64) and both the search and the
   targets run there, the lights from the lat-long texels' sums
   (:mod:`usd_shexp.fitting.working_capture`);
1. log fit: ``c = argmin |A c - log(max(E0, floor) / S)|^2`` with ``S`` the
   directional albedo (the model is ``E0_hat = S PQ``, see
   :mod:`usd_shexp.model.probe`) and ``floor = FLOOR_FRACTION * mean radiance`` so
   black texels never give -inf;
2. refinement (Levenberg-Marquardt, ``refine_steps`` iterations, repeated
   ``reweight + 1`` times) of the linear-space error the QA protocol
   measures: for materials ``m`` (dielectric F0 = 0.04 and gold by default)
   the rendered reflectance ``F0_m S PQ + (1 - F0_m) B PQ T`` against the
   truth ``E_m = F0_m E0 + (1 - F0_m) E1``, P, Q and the tail factor T
   jointly from ``T = 1`` (the talk's tail), with weights re-estimated per
   (material, alpha band) between the rounds (see :meth:`Fitter._refine`).
   This removes the dark (Jensen) bias of the log fit and fits the Fresnel
   tail where the viewer sees it.

The heavy products run with BLAS held to one thread (:func:`one_blas_thread`),
so coefficients are bit-identical whatever the machine's BLAS thread count.

An environment whose mean radiance is zero (a closed dark room) fits to the
*dark probe*: ``PQ = DARK_E0`` everywhere (``E0_hat = DARK_E0 S``), with a warning.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from usd_shexp.model.brdf import dfg_table
from usd_shexp.fitting.fit_samples import fit_samples
from usd_shexp.envmap.environment import CUBE, LATLONG, Environment
from usd_shexp.fitting.fit_settings import (  # noqa: F401
    MAX_ALPHA_ORDERS,
    MIN_SAMPLES_PER_COEFFICIENT,
    PRESETS,
    TALK,
    FitSettings,
)
from usd_shexp.model.p_lobe import rounded
from usd_shexp.model.probe import ShExpProbe, alpha_term_counts, design_matrix, reflect_frame, tail_matrix
from usd_shexp.fitting.refine import Refiner, kernels
from usd_shexp.fitting.target_tables import TargetTables
from usd_shexp.fitting.working_capture import reduced, split_lights
from usd_shexp.model.sh import num_coefficients
from usd_shexp.task_pool import one_blas_thread  # noqa: F401  (public here: benchmarks use it)

#: Target floor as a fraction of the capture's mean radiance (max over channels).
FLOOR_FRACTION = 1e-4
#: Reconstruction level of the dark probe: 2^-20 (about 1e-6).
DARK_E0 = 2.0 ** -20
#: Materials the refinement balances: name -> RGB F0 (method.md's QA set).
DEFAULT_MATERIALS = {"dielectric": (0.04, 0.04, 0.04), "gold": (1.0, 0.766, 0.336)}


class Fitter:
    """Fits probes with shared, probe-independent tables (see module docstring)."""

    def __init__(self, settings: FitSettings | None = None, materials: dict | None = None, **kwargs):
        settings = settings or FitSettings(**kwargs)
        settings.check()
        self.settings = settings
        with one_blas_thread():
            self._build(settings, materials)

    def _build(self, settings: FitSettings, materials: dict | None) -> None:
        self.n, self.v, self.alpha = fit_samples(settings.samples, settings.alpha_range, settings.seed)
        r, h, nv = reflect_frame(self.n, self.v)
        c_p, c_q, c_t = settings.attenuation
        self.design = design_matrix(r, h, self.alpha, settings.p_degree, settings.q_degree, c_p, c_q,
                                    settings.p_alpha_degrees, settings.q_alpha_degree, settings.alpha_range,
                                    rounded(settings.p_lobe))
        self.tail = tail_matrix(r, self.alpha, settings.t_degree, c_t)
        q, r_ = np.linalg.qr(self.design)
        self._r_inv_qt = np.linalg.solve(r_, q.T)  # least-squares solver of the log fit, (K, M)
        self.refiner = Refiner(self.design, self.tail)
        self.target_tables = TargetTables.from_samples(self.n, self.v, self.alpha, settings.target_face)
        table = dfg_table()
        self.albedo = table.albedo(nv, self.alpha)  # S(n.v, alpha)
        self.scale, self.bias = table.scale_bias(nv, self.alpha)  # A, B
        self.f0 = np.array(list((materials or DEFAULT_MATERIALS).values()), dtype=np.float64)  # (m, 3)
        self.n_p = num_coefficients(settings.p_degree)
        self.n_q = num_coefficients(settings.q_degree) - 1
        self.n_pa, _ = alpha_term_counts(settings.p_alpha_degrees, settings.q_alpha_degree)
        lo_r, hi_r = np.sqrt(settings.alpha_range[0]), np.sqrt(settings.alpha_range[1])
        self.alpha_bin = np.minimum(
            ((np.sqrt(self.alpha) - lo_r) / (hi_r - lo_r) * settings.alpha_bins).astype(np.int64), settings.alpha_bins - 1
        )
        self._bin_onehot = np.eye(settings.alpha_bins)[self.alpha_bin]  # (M, bins)
        self._bin_counts = np.maximum(self._bin_onehot.sum(axis=0), 1.0)

    # -- targets --------------------------------------------------------------
    def capture_radiance(self, env: Environment) -> np.ndarray:
        """The capture's texel radiance on the target grid, ``(6F^2, 3)``, ``F = target_face``.

        Area-averaged resampling (:meth:`Environment.to_cube`), an exact box mip
        when the capture is a cube of face ``target_face * 2^k``; a lat-long is first
        reduced to the working cube (:func:`usd_shexp.fitting.working_capture.reduced`).
        """
        face = self.settings.target_face
        if env.layout == LATLONG:
            env = reduced(env, self.settings.working_face())
        if env.layout == CUBE and env.shape[1] == face:
            return env.radiance()
        return env.to_cube(face).radiance()

    def targets(self, env: Environment) -> tuple[np.ndarray, np.ndarray]:
        """Exact-quadrature ``E0, E1`` at the fit samples, ``(M, 3)`` each."""
        lrad = self.capture_radiance(env)
        with one_blas_thread():
            e0, e1 = self.target_tables.products(lrad)
        return e0.astype(np.float64), e1.astype(np.float64)

    # -- solve ----------------------------------------------------------------
    def fit(self, env: Environment) -> ShExpProbe:
        """Fit one probe to ``env``."""
        return self.fit_many([env])[0]

    def fit_many(self, envs: list[Environment], return_exceptions: bool = False) -> list:
        """Fit a batch of probes at once (one set of matrix products for all).

        Results are deterministic for a given batch and do not depend on the
        BLAS thread count (the heavy products run on one thread); a probe
        whose fit fails (non-finite coefficients) raises, or with
        ``return_exceptions`` comes back as the exception so the others are kept.
        """
        s = self.settings
        with one_blas_thread():  # every product and sum, the capture levels' too: the same bits whatever the BLAS
            if s.lights:  # the brightest peaks become the probes' disc lights; SHE fits the rest (on the working cube)
                face = s.working_face()  # the working cube (fitting.working_capture)
                split = [split_lights(e, face, s.lights, s.light_threshold, s.light_radius, s.light_min_share)
                         for e in envs]
                envs, lights = [r for r, _ in split], [ls for _, ls in split]
            rad = np.stack([self.capture_radiance(e) for e in envs], axis=-1)  # (T, 3, B)
            t, c, b = rad.shape
            flat = rad.reshape(t, c * b)
            e0, e1 = self.target_tables.products(flat)
            e0 = e0.astype(np.float64).reshape(-1, c, b).transpose(2, 0, 1)  # (B, M, 3)
            e1 = e1.astype(np.float64).reshape(-1, c, b).transpose(2, 0, 1)
            levels = np.array([np.max(e.mean_radiance()) for e in envs])
        probes = self.fit_targets(e0, e1, levels, [e.source for e in envs], return_exceptions)
        if s.lights:
            for probe, ls in zip(probes, lights):
                if isinstance(probe, ShExpProbe):
                    probe.lights = ls
        return probes

    def fit_targets(self, e0, e1, levels, sources=None, return_exceptions: bool = False) -> list:
        """Fit from targets ``E0, E1`` ``(B, M, 3)`` and capture levels ``(B,)``.

        ``levels``: each capture's mean radiance (max over channels); zero
        means a black capture, which gets the dark probe with a warning.
        """
        e0, e1 = np.atleast_3d(e0), np.atleast_3d(e1)
        count = e0.shape[0]
        sources = sources or [None] * count
        levels = np.asarray(levels, dtype=np.float64)
        dark = ~np.isfinite(levels) | (levels <= 0.0)
        for i in np.flatnonzero(dark):
            warnings.warn(f"{sources[i] or 'environment'}: environment is black; fitted to the dark probe", stacklevel=3)
        floor = FLOOR_FRACTION * np.where(dark, 1.0, levels)[:, None, None]
        e0c = np.maximum(e0, floor)
        # Problems are (probe, channel) pairs: columns p = 3 b + c.
        t0 = e0c.transpose(1, 0, 2).reshape(e0.shape[1], -1)  # (M, P)
        t1 = np.maximum(e1, 0.0).transpose(1, 0, 2).reshape(e1.shape[1], -1)
        with one_blas_thread():
            x = self._r_inv_qt @ np.log(t0 / self.albedo[:, None])  # log fit, (K, P)
            tt = np.zeros((self.tail.shape[1], x.shape[1]))  # T = 1: the talk's tail to start from
            x, tt, u = self._refine(x, tt, t0, t1, count)
            coeffs = x.reshape(x.shape[0], count, 3).transpose(1, 0, 2)  # (B, K, 3)
            tails = tt.reshape(tt.shape[0], count, 3).transpose(1, 0, 2)  # (B, Kt, 3)
            pred = (u * self.albedo[:, None]).reshape(-1, count, 3).transpose(1, 0, 2)  # E0_hat = S PQ
        errs = np.sqrt(np.mean((pred - e0) ** 2, axis=(1, 2)) / np.maximum(np.mean(e0 * e0, axis=(1, 2)), 1e-30))
        dark_coeffs = np.zeros(coeffs.shape[1:])
        dark_coeffs[0] = np.log(DARK_E0) * np.sqrt(4.0 * np.pi)  # exp(p_0 Y_0) = DARK_E0
        out = []
        for i in range(count):
            if dark[i]:
                out.append(self._probe(dark_coeffs, np.zeros(tails.shape[1:]), 0.0))
            elif not (np.all(np.isfinite(coeffs[i])) and np.all(np.isfinite(tails[i]))):
                exc = FloatingPointError(f"{sources[i] or 'environment'}: SHE fit produced non-finite coefficients")
                if not return_exceptions:
                    raise exc
                out.append(exc)
            else:
                out.append(self._probe(coeffs[i], tails[i], float(errs[i])))
        return out

    def _refine(self, x, tt, t0: np.ndarray, t1: np.ndarray, count: int):
        """Levenberg-Marquardt (:mod:`usd_shexp.fitting.refine`) on the linear-space error of all materials.

        For problem p (a probe's colour channel c) and material m the
        prediction at sample s is ``F0_mc S_s PQ + (1 - F0_mc) B_s PQ T``
        against ``E_m = F0_mc E0 + (1 - F0_mc) E1``.  The weights are
        re-estimated ``reweight`` times as ``MSE^-reweight_power`` of the
        current fit within the sample's (material, alpha-bin) cell:
        iteratively reweighted least squares toward the geometric mean of
        per-case errors the QA protocol reports.  Since ``k1``, ``k2`` and
        the weight factor into per-sample and per-(material, bin, problem)
        parts, the sums over materials the refiner needs are formed from
        ``(bins, P)`` mixes of the weights, never as ``(m, M, P)`` arrays.
        Returns the refined ``x (K, P)``, ``tt (Kt, P)`` and ``PQ`` there
        (``(M, P)`` float32, as the refinement evaluated it).
        """
        s = self.settings
        f0 = np.tile(self.f0, (1, count))[:, None, :]  # (m, 1, P): channel c of every probe
        # Per material: k1 = F0 S, k2 = (1 - F0) B, E = F0 E0 + (1 - F0) E1, and the weight is
        # emphasis(s) w[m, bin(s), p]; so the sums over materials of the module docstring of
        # :mod:`usd_shexp.fitting.refine` are S^2, S B, B^2 (times emphasis) times these per-bin mixes.
        mix11, mix12, mix22 = f0 * f0, f0 * (1.0 - f0), (1.0 - f0) ** 2  # (m, 1, P)
        emphasis = s.emphasis(self.alpha).astype(np.float32)  # (M,)
        # E_m^2 = mix11 E0^2 + 2 mix12 E0 E1 + mix22 E1^2
        scale2 = np.maximum(mix11 * np.mean(t0 * t0, axis=0) + 2.0 * mix12 * np.mean(t0 * t1, axis=0)
                            + mix22 * np.mean(t1 * t1, axis=0), 1e-30)  # (m, 1, P): mean E_m^2
        # float32 per-sample terms (the LM cost sums accumulate in float64): half the memory traffic
        sa, sb = self.albedo.astype(np.float32), self.bias.astype(np.float32)  # (M,)
        t0, t1 = t0.astype(np.float32), t1.astype(np.float32)
        onehot = self._bin_onehot.T.astype(np.float32)  # (bins, M)
        w = np.broadcast_to(1.0 / scale2, (scale2.shape[0], s.alpha_bins, scale2.shape[2]))  # (m, bins, P)
        terms = np.empty((6,) + t0.shape, dtype=np.float32)  # c11, c12, c22, d1, d2, sqrt(det): refine's terms
        products = np.empty((3,) + t0.shape, dtype=np.float32)  # ea ea, ea eb, eb eb
        prediction = None  # (PQ, PQ T) at the current coefficients, carried from round to round
        for round_ in range(s.reweight + 1):
            mixed = np.stack([np.sum(w * mix, axis=0) for mix in (mix11, mix12, mix22)])  # (3, bins, P)
            root_det = np.sqrt(np.maximum(mixed[0] * mixed[2] - mixed[1] ** 2, 0.0))
            kernels().weight_terms(mixed.astype(np.float32), root_det.astype(np.float32), self.alpha_bin, emphasis, sa, sb, t0, t1, terms)
            x, tt, u, uw = self.refiner.run(x, tt, terms, s.refine_steps, prediction)
            prediction = (u, uw)
            if round_ == s.reweight:
                break  # the weights of a round after the last are not needed (u: PQ, returned)
            # E0 error ea = S u - E0, E1 error eb = B uw - E1: material m's error is F0 ea + (1 - F0) eb
            kernels().error_products(u, uw, sa, sb, t0, t1, products)
            means = [(onehot @ v).astype(np.float64) / self._bin_counts[:, None] for v in products]
            cell = mix11 * means[0] + 2.0 * mix12 * means[1] + mix22 * means[2]  # (m, bins, P)
            w = np.maximum(cell, 1e-6 * scale2) ** -s.reweight_power
        return x, tt, u

    def _probe(self, coeffs: np.ndarray, tail: np.ndarray, err: float) -> ShExpProbe:
        s = self.settings
        a, b, c = self.n_p, self.n_p + self.n_q, self.n_p + self.n_q + self.n_pa  # x = [p; q; p_alpha; q_alpha]
        return ShExpProbe(
            p=coeffs[:a],
            q=coeffs[a:b],
            p_alpha=coeffs[b:c],
            p_alpha_degrees=s.p_alpha_degrees,
            q_alpha=coeffs[c:],
            q_alpha_degree=s.q_alpha_degree,
            p_degree=s.p_degree,
            q_degree=s.q_degree,
            alpha_range=s.alpha_range,
            samples=s.samples,
            seed=s.seed,
            fit_error=err,
            attenuation=s.attenuation,
            t=tail,
            t_degree=s.t_degree,
            p_lobe=s.p_lobe,
        )


_FITTERS: dict[FitSettings, Fitter] = {}


def get_fitter(settings: FitSettings) -> Fitter:
    """A process-wide cached :class:`Fitter` for ``settings``."""
    if settings not in _FITTERS:
        _FITTERS[settings] = Fitter(settings)
    return _FITTERS[settings]


def fit(env: Environment, settings: FitSettings | None = None, **kwargs) -> ShExpProbe:
    """Fit SHE coefficients to ``env`` (see the module docstring).

    ``settings`` (default: the measured :class:`FitSettings`), or any of its
    fields as keywords (``samples``, ``target_face``, ``p_degree``, ...).
    The probe-independent tables are cached per settings, so fitting many
    probes with the same settings pays for them once.
    """
    if settings is None:
        if "alpha_range" in kwargs:
            kwargs["alpha_range"] = (float(kwargs["alpha_range"][0]), float(kwargs["alpha_range"][1]))
        settings = FitSettings(**kwargs)
    elif kwargs:
        settings = replace(settings, **kwargs)
    return get_fitter(settings).fit(env)
