"""`ShExpProbe`: one probe's SHE coefficients and their reconstruction.

Model (method.md, "The SHE model"), per colour channel::

    r   = 2 (n.v) n - v                     reflection
    h_r = normalize(n + r)                  half-reflection
    g_l(alpha; c) = exp(-l (l+1) c alpha)   band attenuation
    log PQ = sum_{i < (Lp+1)^2}     g_l(i)(alpha_p; c_p) Y_i(d)   p_i
           + sum_{1 <= i < (Lq+1)^2} g_l(i)(alpha; c_q) Y_i(h_r) q_i
           + sum_k phi^k sum_{i < (L_k+1)^2} g_l(i)(alpha_p; c_p) Y_i(d) p^(k)_i  (alpha terms)
           + phi sum_{1 <= i < (L'+1)^2} g_l(i)(alpha; c_q) Y_i(h_r) q'_i
    phi    = (2 alpha - lo - hi) / (hi - lo)  in [-1, 1] over the fitted range
    d, alpha_p                          P's lobe (below; d = r, alpha_p = alpha without one)
    log T  = sum_{i < (Lt+1)^2}     g_l(i)(alpha; c_t) Y_i(r)   t_i   (T = 1 without a tail block)
    E0_hat = S(n.v, alpha) PQ
    E1_hat = B(n.v, alpha) PQ T
    E_hat  = F0 E0_hat + (1 - F0) E1_hat = F0 S PQ + (1 - F0) B PQ T

The *alpha terms* (``p_alpha_degrees = (L_1, L_2, ...)``: P's low bands
up to degree ``L_k`` get a coefficient of ``phi^k``; ``q_alpha_degree = L'``:
Q's bands 1..L' a coefficient of ``phi``) let the low bands' coefficients
vary with roughness as polynomials, ``p_i(alpha) = p_i + phi p^(1)_i + phi^2
p^(2)_i``: the fixed attenuation ``g_l`` alone cannot follow how a real
capture's filtered log radiance changes with alpha.  None (the fallback, and
the talk's model) is the model without them.

*P's lobe* (``p_lobe = (kappa, e, beta, f)``, :mod:`usd_shexp.model.p_lobe`): P
and its alpha terms are evaluated at a direction ``d`` that leans from ``r``
toward the normal and with a roughness ``alpha_p`` that sharpens their band
attenuation at grazing views; :data:`NO_LOBE`, the fallback and the talk's
model, is ``d = r``, ``alpha_p = alpha``.  T keeps ``r`` and ``alpha``.

plus, for a probe with ``lights`` (the brightest sources split off the
capture before the fit, :mod:`usd_shexp.model.probe_lights`), their GGX terms
added to E0_hat and E1_hat.

with S, A = S - B, B the DFG integrals and ``(c_p, c_q, c_t)`` the probe's
``attenuation``.  The talk's model is ``c = 1/2`` for all (the von
Mises-Fisher attenuation of concentration 1/alpha) and ``T = 1``, i.e.
``E_hat = (F0 A + B) PQ``; the fit's default uses weaker attenuation and a
fitted tail factor T (see :mod:`usd_shexp.fit`).  The directional albedo S is
factored out of E0 before the SH
exponential: method.md's literal ``E0_hat = PQ`` cannot represent even a
constant environment, whose E0 = S(n.v, alpha) varies threefold over the
alpha range at normal incidence and depends on n.v, which is a function of
neither r nor h_r alone.  With S factored out a constant environment is the
single coefficient p_0, and the shader needs the same DFG LUT (A, B) as
split-sum; the stored coefficients encode the *albedo-normalised* reflected
radiance PQ (E0 = S PQ), not log E0.
Coefficients are stored as float32 (the precision USD's ``color3f[]``
carries), so a probe round-trips bit-identically through a prim or JSON.
Roughness outside ``alpha_range`` is clamped into it: the model extrapolates
badly there.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from usd_shexp.model.brdf import dfg_table
from usd_shexp.model.p_lobe import NO_LOBE, lobe_frame, lobe_problem, rounded
from usd_shexp.model.probe_lights import LIGHT_FLOATS, as_rows, light_terms
from usd_shexp.model.sh import TALK_ATTENUATION, num_coefficients, real_sh, vmf_attenuation

#: Working colour space of every coefficient unless a probe says otherwise.
WORKING_SPACE = "lin_rec709_scene"


def _normalize(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-300)


def reflect_frame(n: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(r, h_r, n.v)`` for unit ``n, v`` ``[..., 3]``; ``n.v`` clamped to [0, 1]."""
    n = np.asarray(n, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    nv = np.clip(np.sum(n * v, axis=-1), 0.0, 1.0)
    r = 2.0 * nv[..., None] * n - v
    r = _normalize(r)
    h = _normalize(n + r)
    return r, h, nv


def alpha_factor(alpha: np.ndarray, alpha_range: tuple[float, float]) -> np.ndarray:
    """``phi = (2 alpha - lo - hi) / (hi - lo)``: -1 at the fitted range's low end, +1 at its high end."""
    lo, hi = (float(a) for a in alpha_range)
    return (2.0 * np.asarray(alpha, dtype=np.float64) - lo - hi) / (hi - lo)


def alpha_term_counts(p_alpha_degrees, q_alpha_degree: int) -> tuple[int, int]:
    """Coefficients a channel of the alpha terms: ``(sum_k (L_k+1)^2, (L'+1)^2 - 1)`` (0 for none)."""
    return (sum(num_coefficients(int(d)) for d in p_alpha_degrees),
            num_coefficients(q_alpha_degree) - 1 if q_alpha_degree >= 1 else 0)


def design_matrix(
    r: np.ndarray,
    h: np.ndarray,
    alpha: np.ndarray,
    p_degree: int,
    q_degree: int,
    c_p: float = TALK_ATTENUATION,
    c_q: float = TALK_ATTENUATION,
    p_alpha_degrees: tuple[int, ...] = (),
    q_alpha_degree: int = -1,
    alpha_range: tuple[float, float] = (0.25, 1.0),
    p_lobe: tuple[float, float, float, float] = NO_LOBE,
) -> np.ndarray:
    """Rows ``[gY(d), gY(h_r) without DC, phi^k gY(d) up to L_k for each k, phi gY(h_r) 1..L']``.

    The matrix ``[N, K]`` that maps the stacked coefficients ``[p; q;
    p_alpha; q_alpha]`` to log PQ (module docstring; ``g`` with ``c_p`` on
    the ``Y(d)`` columns, at ``alpha_p``, and ``c_q`` on the ``Y(h_r)`` ones;
    ``d, alpha_p``: :func:`usd_shexp.model.p_lobe.lobe_frame`).
    """
    npc, nqc = num_coefficients(p_degree), num_coefficients(q_degree)
    alpha = np.broadcast_to(np.asarray(alpha, dtype=np.float64), r.shape[:-1])
    p_alpha_degrees = tuple(int(d) for d in p_alpha_degrees)
    top_p = max((p_degree,) + p_alpha_degrees)
    top_q = max(q_degree, q_alpha_degree)
    d, alpha_p = lobe_frame(r, h, alpha, p_lobe)
    yp_all = real_sh(top_p, d) * vmf_attenuation(num_coefficients(top_p), alpha_p, c_p)
    yq_all = real_sh(top_q, h) * vmf_attenuation(num_coefficients(top_q), alpha, c_q)
    cols = [yp_all[..., :npc], yq_all[..., 1:nqc]]
    if p_alpha_degrees or q_alpha_degree >= 1:
        phi = alpha_factor(alpha, alpha_range)[..., None]
        for k, degree in enumerate(p_alpha_degrees, start=1):
            cols.append(yp_all[..., : num_coefficients(degree)] * phi**k)
        if q_alpha_degree >= 1:
            cols.append(yq_all[..., 1 : num_coefficients(q_alpha_degree)] * phi)
    return np.concatenate(cols, axis=-1)


def tail_matrix(r: np.ndarray, alpha: np.ndarray, t_degree: int, c_t: float = TALK_ATTENUATION) -> np.ndarray:
    """Rows ``g(alpha; c_t) Y(r)`` of the tail factor's exponent: ``[N, (Lt+1)^2]``.

    ``t_degree = -1`` (no tail term) gives ``[N, 0]``.
    """
    alpha = np.broadcast_to(np.asarray(alpha, dtype=np.float64), r.shape[:-1])
    if t_degree < 0:
        return np.zeros(r.shape[:-1] + (0,))
    return real_sh(t_degree, r) * vmf_attenuation(num_coefficients(t_degree), alpha, c_t)


def broadcast_inputs(n, v, alpha, f0):
    """Common broadcasting of ``(N, 3)`` n, v; scalar or ``(N,)`` alpha; f0.

    Returns ``n, v`` as ``(N, 3)``, ``alpha`` as ``(N,)`` and ``f0`` as
    ``(N, 3)`` or None.
    """
    n = np.atleast_2d(np.asarray(n, dtype=np.float64))
    v = np.atleast_2d(np.asarray(v, dtype=np.float64))
    n, v = np.broadcast_arrays(n, v)
    count = n.shape[0]
    alpha = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (count,))
    if f0 is not None:
        f0 = np.asarray(f0, dtype=np.float64)
        if f0.ndim == 0:
            f0 = np.full((count, 3), float(f0))
        f0 = np.broadcast_to(f0, (count, 3))
    return n, v, alpha, f0


@dataclass
class ShExpProbe:
    """SHE coefficients of one probe.

    ``p``: ``((p_degree+1)^2, 3)`` float32, SH index order ``l*l + l + m``.
    ``q``: ``((q_degree+1)^2 - 1, 3)`` float32, Q without its DC term.
    ``alpha_range``: ``(lo, hi)``, the GGX alpha range the fit covers.
    ``attenuation``: ``(c_p, c_q, c_t)``, the band attenuation constants of
    ``g_l(alpha; c) = exp(-l (l+1) c alpha)`` (talk: 1/2 each).
    ``t``: ``((t_degree+1)^2, 3)`` float32, the tail factor's coefficients;
    ``t_degree = -1`` means no tail term (``T = 1``, ``t`` of shape ``(0, 3)``).
    ``lights``: ``(k, 7)`` float32 disc lights ``[direction xyz, power rgb,
    angular diameter in degrees]`` (:mod:`usd_shexp.model.probe_lights`; ``k = 0``:
    none; angle 0: a point light; rows of 6 read as angle 0).
    ``p_alpha``: ``(sum_k (L_k+1)^2, 3)`` float32, the alpha terms of P
    (``p_alpha_degrees = (L_1, L_2, ...)``, order k's block after order
    k-1's); ``q_alpha``: ``((L'+1)^2 - 1, 3)``, Q's (``q_alpha_degree = L'``,
    -1: none).  Empty by default (no alpha terms, the talk's model).
    ``p_lobe``: ``(kappa, e, beta, f)`` of P's lobe (:mod:`usd_shexp.model.p_lobe`;
    default :data:`NO_LOBE`), rounded to float16 numbers.
    ``color_space``: colour space of the reconstructed radiance.
    Provenance: ``samples`` (fit sample count), ``seed``, ``fit_error``
    (relative RMS error of E0 over the fit samples).
    """

    p: np.ndarray
    q: np.ndarray
    p_degree: int = 4
    q_degree: int = 2
    alpha_range: tuple[float, float] = (0.25, 1.0)
    color_space: str = WORKING_SPACE
    samples: int = 0
    seed: int = 0
    fit_error: float = float("nan")
    extra: dict[str, Any] = field(default_factory=dict)
    attenuation: tuple[float, float, float] = (TALK_ATTENUATION,) * 3
    t: np.ndarray | None = None
    t_degree: int = -1
    lights: np.ndarray | None = None
    p_alpha: np.ndarray | None = None
    p_alpha_degrees: tuple[int, ...] = ()
    q_alpha: np.ndarray | None = None
    q_alpha_degree: int = -1
    p_lobe: tuple[float, float, float, float] = NO_LOBE

    def __post_init__(self):
        self.p = np.ascontiguousarray(self.p, dtype=np.float32)
        self.q = np.ascontiguousarray(self.q, dtype=np.float32)
        self.p_degree, self.q_degree, self.t_degree = int(self.p_degree), int(self.q_degree), int(self.t_degree)
        self.t = np.ascontiguousarray(np.zeros((0, 3)) if self.t is None else self.t, dtype=np.float32).reshape(-1, 3)
        self.p_alpha_degrees = tuple(int(d) for d in self.p_alpha_degrees)
        self.q_alpha_degree = int(self.q_alpha_degree)
        self.p_alpha = np.ascontiguousarray(np.zeros((0, 3)) if self.p_alpha is None else self.p_alpha,
                                            dtype=np.float32).reshape(-1, 3)
        self.q_alpha = np.ascontiguousarray(np.zeros((0, 3)) if self.q_alpha is None else self.q_alpha,
                                            dtype=np.float32).reshape(-1, 3)
        self.lights = as_rows(np.zeros((0, LIGHT_FLOATS)) if self.lights is None else self.lights)
        # float32, the precision of USD's float2 shexp:alphaRange and float shexp:*Attenuation, so they round-trip.
        self.alpha_range = tuple(float(np.float32(a)) for a in self.alpha_range)
        self.attenuation = tuple(float(np.float32(c)) for c in self.attenuation)
        self.p_lobe = rounded(self.p_lobe)
        problem = lobe_problem(self.p_lobe)
        if problem:
            raise ValueError(f"ShExpProbe.p_lobe {problem}")
        want_p = (num_coefficients(self.p_degree), 3)
        want_q = (num_coefficients(self.q_degree) - 1, 3)
        want_t = (num_coefficients(self.t_degree) if self.t_degree >= 0 else 0, 3)
        if self.p.shape != want_p:
            raise ValueError(f"ShExpProbe.p must have shape {want_p} for p_degree {self.p_degree}, got {self.p.shape}")
        if self.q.shape != want_q:
            raise ValueError(f"ShExpProbe.q must have shape {want_q} for q_degree {self.q_degree}, got {self.q.shape}")
        if self.t_degree < -1 or self.t.shape != want_t:
            raise ValueError(f"ShExpProbe.t must have shape {want_t} for t_degree {self.t_degree}, got {self.t.shape}")
        if any(d < 0 for d in self.p_alpha_degrees) or self.q_alpha_degree < -1:
            raise ValueError(f"ShExpProbe alpha-term degrees must be >= 0 (P) and >= -1 (Q), got "
                             f"{self.p_alpha_degrees}, {self.q_alpha_degree}")
        want_pa, want_qa = alpha_term_counts(self.p_alpha_degrees, self.q_alpha_degree)
        if self.p_alpha.shape != (want_pa, 3) or self.q_alpha.shape != (want_qa, 3):
            raise ValueError(f"ShExpProbe.p_alpha / q_alpha must have shapes {(want_pa, 3)} / {(want_qa, 3)} for alpha "
                             f"degrees {self.p_alpha_degrees} / {self.q_alpha_degree}, got {self.p_alpha.shape} / "
                             f"{self.q_alpha.shape}")
        lo, hi = self.alpha_range
        if not (0.0 < lo < hi <= 1.0):
            raise ValueError(f"ShExpProbe.alpha_range must satisfy 0 < lo < hi <= 1, got {self.alpha_range}")
        norms = np.linalg.norm(self.lights[:, :3].astype(np.float64), axis=1)
        if not (np.all(np.isfinite(self.lights)) and np.all(np.abs(norms - 1.0) < 1e-3) and np.all(self.lights[:, 3:] >= 0)
                and np.all(self.lights[:, 6] <= 180.0)):
            raise ValueError(f"ShExpProbe.lights must be rows [unit direction, power >= 0, angle in [0, 180] degrees], "
                             f"got {self.lights.tolist()}")
        if len(self.attenuation) != 3 or not all(np.isfinite(c) and c >= 0.0 for c in self.attenuation):
            raise ValueError(f"ShExpProbe.attenuation must be three finite constants >= 0, got {self.attenuation}")

    # -- reconstruction ---------------------------------------------------
    def clamp_alpha(self, alpha: np.ndarray) -> np.ndarray:
        """Clamp roughness into the fitted range, warning when it had to."""
        lo, hi = self.alpha_range
        alpha = np.asarray(alpha, dtype=np.float64)
        if np.any((alpha < lo - 1e-9) | (alpha > hi + 1e-9)):
            warnings.warn(
                f"alpha outside the fitted range [{lo}, {hi}] is clamped; SHE extrapolates badly there",
                stacklevel=3,
            )
        return np.clip(alpha, lo, hi)

    def log_radiance(self, n: np.ndarray, v: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """log P Q, ``(N, 3)``, for broadcast ``(N, 3)`` n, v and ``(N,)`` alpha."""
        r, h, _ = reflect_frame(n, v)
        a = self.design(r, h, alpha)
        coeffs = np.concatenate([self.p, self.q, self.p_alpha, self.q_alpha]).astype(np.float64)
        return a @ coeffs

    def log_tail(self, n: np.ndarray, v: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """log T, ``(N, 3)`` (zeros without a tail block)."""
        r, _, _ = reflect_frame(n, v)
        return tail_matrix(r, alpha, self.t_degree, self.attenuation[2]) @ self.t.astype(np.float64)

    def design(self, r: np.ndarray, h: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """This probe's design matrix ``[N, K]`` (see :func:`design_matrix`)."""
        c_p, c_q, _ = self.attenuation
        return design_matrix(r, h, alpha, self.p_degree, self.q_degree, c_p, c_q, self.p_alpha_degrees,
                             self.q_alpha_degree, self.alpha_range, self.p_lobe)

    def terms(self, n, v, alpha) -> tuple[np.ndarray, np.ndarray]:
        """``(E0_hat, E1_hat) = (S PQ, B PQ T)``, each ``(N, 3)``, alpha clamped."""
        n, v, alpha, _ = broadcast_inputs(n, v, alpha, None)
        alpha = self.clamp_alpha(alpha)
        pq = np.exp(np.minimum(self.log_radiance(n, v, alpha), 80.0))
        _, _, nv = reflect_frame(n, v)
        scale, bias = dfg_table().scale_bias(nv, alpha)
        tail = np.exp(np.minimum(self.log_tail(n, v, alpha), 80.0)) if self.t_degree >= 0 else 1.0
        e0, e1 = pq * (scale + bias)[:, None], pq * tail * bias[:, None]
        if len(self.lights):
            l0, l1 = light_terms(self.lights, n, v, alpha)
            e0, e1 = e0 + l0, e1 + l1
        return e0, e1

    def evaluate(self, n, v, alpha, f0=None) -> np.ndarray:
        """Reconstructed reflectance ``(N, 3)``: E0_hat, or E_hat when ``f0`` is given.

        ``E_hat = F0 S PQ + (1 - F0) B PQ T`` (the reference implementation of
        the model in the module docstring).  ``n, v``: ``(N, 3)`` unit vectors
        (v toward the viewer); ``alpha``: scalar or ``(N,)``; ``f0``: None,
        scalar, RGB or ``(N, 3)``.
        """
        n, v, alpha, f0 = broadcast_inputs(n, v, alpha, f0)
        e0, e1 = self.terms(n, v, alpha)
        if f0 is None:
            return e0
        return f0 * e0 + (1.0 - f0) * e1

    # -- storage ----------------------------------------------------------
    @property
    def coefficient_count(self) -> int:
        """Coefficients per colour channel (P + Q + T + alpha terms; 33 for the talk's degrees)."""
        return self.p.shape[0] + self.q.shape[0] + self.t.shape[0] + self.p_alpha.shape[0] + self.q_alpha.shape[0]

    def nbytes(self, dtype="float32") -> int:
        """Bytes as the engine buffer stores the probe with scalar type ``dtype`` (docs/engine.md), e.g. 396 for
        the talk's model as float32: the coefficients in ``dtype``, and per light its direction and angle in
        ``dtype`` and its power in float32 (a sun's power can exceed float16's range)."""
        size = np.dtype(dtype).itemsize
        return self.coefficient_count * 3 * size + len(self.lights) * (4 * size + 12)

    def astype(self, dtype) -> "ShExpProbe":
        """This probe rounded through ``dtype`` as the engine buffer stores it (e.g. float16): the
        coefficients and the lights' directions and angles; the lights' powers stay float32."""
        def cast(a):
            return a.astype(dtype).astype(np.float32)

        lights = self.lights.copy()
        lights[:, :3], lights[:, 6] = cast(lights[:, :3]), cast(lights[:, 6])
        return replace(self, p=cast(self.p), q=cast(self.q), t=cast(self.t), p_alpha=cast(self.p_alpha),
                       q_alpha=cast(self.q_alpha), lights=lights, extra=dict(self.extra))

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (JSON-safe); float32 values survive exactly."""
        return {
            "p": self.p.astype(np.float64).tolist(),
            "q": self.q.astype(np.float64).tolist(),
            "t": self.t.astype(np.float64).tolist(),
            "lights": self.lights.astype(np.float64).tolist(),
            "p_alpha": self.p_alpha.astype(np.float64).tolist(),
            "p_alpha_degrees": list(self.p_alpha_degrees),
            "q_alpha": self.q_alpha.astype(np.float64).tolist(),
            "q_alpha_degree": self.q_alpha_degree,
            "p_degree": self.p_degree,
            "q_degree": self.q_degree,
            "t_degree": self.t_degree,
            "attenuation": list(self.attenuation),
            "p_lobe": list(self.p_lobe),
            "alpha_range": list(self.alpha_range),
            "color_space": self.color_space,
            "samples": self.samples,
            "seed": self.seed,
            "fit_error": None if np.isnan(self.fit_error) else float(self.fit_error),
            "extra": dict(self.extra),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ShExpProbe":
        """Inverse of :meth:`to_dict` (a dict without tail or attenuation is the talk's model)."""
        fe = data.get("fit_error")
        return cls(
            p=np.asarray(data["p"], dtype=np.float32),
            q=np.asarray(data["q"], dtype=np.float32).reshape(-1, 3),
            p_degree=data["p_degree"],
            q_degree=data["q_degree"],
            alpha_range=tuple(data["alpha_range"]),
            color_space=data.get("color_space", WORKING_SPACE),
            samples=data.get("samples", 0),
            seed=data.get("seed", 0),
            fit_error=float("nan") if fe is None else float(fe),
            extra=dict(data.get("extra", {})),
            attenuation=tuple(data.get("attenuation", (TALK_ATTENUATION,) * 3)),
            t=np.asarray(data.get("t", []), dtype=np.float32).reshape(-1, 3),
            t_degree=data.get("t_degree", -1),
            lights=as_rows(data.get("lights", [])),
            p_alpha=np.asarray(data.get("p_alpha", []), dtype=np.float32).reshape(-1, 3),
            p_alpha_degrees=tuple(data.get("p_alpha_degrees", ())),
            q_alpha=np.asarray(data.get("q_alpha", []), dtype=np.float32).reshape(-1, 3),
            q_alpha_degree=data.get("q_alpha_degree", -1),
            p_lobe=tuple(data.get("p_lobe", NO_LOBE)),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_json(cls, text: str) -> "ShExpProbe":
        return cls.from_dict(json.loads(text))

    def bit_equal(self, other: "ShExpProbe") -> bool:
        """True when coefficients, lights, degrees, attenuation, P's lobe and range are bit-identical."""
        return (
            self.p_degree == other.p_degree
            and self.q_degree == other.q_degree
            and self.t_degree == other.t_degree
            and self.alpha_range == other.alpha_range
            and self.attenuation == other.attenuation
            and self.p_lobe == other.p_lobe
            and self.p.tobytes() == other.p.tobytes()
            and self.q.tobytes() == other.q.tobytes()
            and self.t.tobytes() == other.t.tobytes()
            and self.lights.tobytes() == other.lights.tobytes()
            and self.p_alpha_degrees == other.p_alpha_degrees
            and self.q_alpha_degree == other.q_alpha_degree
            and self.p_alpha.tobytes() == other.p_alpha.tobytes()
            and self.q_alpha.tobytes() == other.q_alpha.tobytes()
        )
