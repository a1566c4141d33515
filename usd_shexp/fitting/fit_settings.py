"""`FitSettings`: every setting of the SHE fit, stated once, and the named presets (:mod:`usd_shexp.fit` uses them).

A layer records the settings it was baked with (``customLayerData["usdShExp"]["fit"]``);
:meth:`FitSettings.from_record` rebuilds them, a field an older layer lacks taking the value
the fit had before the field existed (the :data:`TALK` model's).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from usd_shexp.model.p_lobe import NO_LOBE, lobe_problem
from usd_shexp.model.probe import alpha_term_counts
from usd_shexp.model.sh import TALK_ATTENUATION, num_coefficients

#: Fewest fit samples per coefficient of a channel (the least-squares problems stay well over-determined).
MIN_SAMPLES_PER_COEFFICIENT = 3
#: P alpha-term orders the engine buffer carries (docs/engine.md).
MAX_ALPHA_ORDERS = 2
@dataclass(frozen=True)
class FitSettings:
    """Every setting of the fit, stated once; the defaults are the measured ones.

    Model (see :mod:`usd_shexp.model.probe`): degrees ``p_degree``/``q_degree`` of P
    and Q, ``t_degree`` of the tail factor T (-1: no tail, ``T = 1``), and the
    band attenuation constants ``p_attenuation``, ``q_attenuation``,
    ``t_attenuation`` of ``g_l(alpha; c) = exp(-l (l+1) c alpha)``.
    Fit: ``samples`` fit samples drawn with ``seed`` over ``alpha_range``;
    ``target_face``: the cube face (texels per edge) on which the capture is
    resampled (area-averaged, an exact box mip when the capture's face is
    ``target_face * 2^k``) and the exact targets are integrated by the
    midpoint rule; Levenberg-Marquardt with ``refine_steps`` steps, repeated
    ``reweight + 1`` times with weights ``MSE^-reweight_power`` per
    (material, alpha bin), ``alpha_bins`` bins uniform in sqrt(alpha), times
    an emphasis per sample that puts more weight on the sharp lobes:
    ``max(1, (alpha / alpha_emphasis_knee)^-alpha_emphasis)``, or with
    ``alpha_emphasis_knee = 0`` (the form before the knee existed)
    ``(alpha / alpha_lo)^-alpha_emphasis``.  Probe lights (:mod:`usd_shexp.model.probe_lights`): up to
    ``lights`` peaks (texels above ``light_threshold`` x the mean luminance
    within ``light_radius`` degrees of the brightest, each carrying more than
    ``light_min_share`` of the capture's luminance power) are split off the
    capture as disc lights before the fit, and SHE fits the rest.

    ``p_lobe = (kappa, e, beta, f)``: P's view-dependent lobe (:mod:`usd_shexp.model.p_lobe`).
    ``work_face``: a lat-long capture is reduced once to a cube of face :meth:`working_face`, and
    the light search and the targets run there, the lights from the lat-long texels' sums
    (:mod:`usd_shexp.fitting.working_capture`; a cube capture is fitted on its own texels);
    0: both at the lat-long's own resolution (the fit before the field existed).

    ``FitSettings()`` is the measured default (benchmarks/bench_core.py, issue
    10's log): Lp 4, Lq 3, Lt 2, the alpha terms ``p_alpha_degrees = (2, 1)``,
    ``q_alpha_degree = 1`` (65 coefficients a channel, 780 bytes as float32),
    P's lobe ``(0.5, 2, 0.4, 1)``, ``c = (0.30, 0.10, 0)``, alpha range
    (0.18, 1), 8,192 samples, face-16 targets, 3 x 4 Levenberg-Marquardt
    steps, power 1 (the geometric mean of per-case MSE the QA reports) and
    emphasis 2 below the knee 0.64 (the sharp lobes, where SHE is weakest,
    weigh most; the rough ones alike), and
    up to 6 probe disc lights (threshold 1.5, radius 8 degrees, at least
    0.5 % of the capture's power each; 28 bytes each as float32, 20 in a
    float16 buffer: at most 948 bytes a probe, 510 in a float16 buffer); a lat-long is
    reduced to a face-64 cube (as the bake's captures are) before both.
    ``FitSettings.preset("talk")`` (:data:`TALK`) is the talk's model with
    the fit as it was before (the numbers of issue 10's first row): ``Lp = 4``,
    ``Lq = 2``, ``c = 1/2`` for all bands, no tail, range (0.25, 1), 2,048 samples, face-32
    targets, 3 x 5 steps, power 1/2, no emphasis, no probe lights, no P lobe, no working cube.  (The steps reuse
    one normal matrix per round, :meth:`usd_shexp.fitting.refine.Refiner.run`.)  The first six fields
    keep their positions (callers pass them positionally).
    """

    p_degree: int = 4
    q_degree: int = 3
    alpha_range: tuple[float, float] = (0.18, 1.0)
    samples: int = 8192
    seed: int = 0
    target_face: int = 16
    refine_steps: int = 4
    reweight: int = 2
    reweight_power: float = 1.0
    alpha_bins: int = 6
    t_degree: int = 2
    p_attenuation: float = 0.30
    q_attenuation: float = 0.10
    t_attenuation: float = 0.0
    alpha_emphasis: float = 2.0
    lights: int = 6
    light_threshold: float = 1.5
    light_radius: float = 8.0
    light_min_share: float = 0.005
    p_alpha_degrees: tuple[int, ...] = (2, 1)
    q_alpha_degree: int = 1
    p_lobe: tuple[float, float, float, float] = (0.5, 2.0, 0.4, 1.0)
    alpha_emphasis_knee: float = 0.64
    work_face: int = 64

    def working_face(self) -> int:
        """The face of the cube a lat-long is reduced to: ``max(work_face, target_face)``, 0 for none."""
        return max(self.work_face, self.target_face) if self.work_face > 0 else 0

    def emphasis(self, alpha: np.ndarray) -> np.ndarray:
        """The per-sample weight on the sharp lobes at ``alpha`` (class docstring)."""
        alpha = np.asarray(alpha, dtype=np.float64)
        if self.alpha_emphasis_knee > 0.0:
            return np.maximum(1.0, (alpha / self.alpha_emphasis_knee) ** -self.alpha_emphasis)
        return (alpha / self.alpha_range[0]) ** -self.alpha_emphasis

    def check(self) -> None:
        """``ValueError`` naming the first setting out of its range (:class:`usd_shexp.fitting.fit.Fitter` calls it)."""
        lo, hi = self.alpha_range
        if not (0.0 < lo < hi <= 1.0):
            raise ValueError(f"alpha_range must satisfy 0 < lo < hi <= 1, got {self.alpha_range}")
        if self.t_degree < -1:
            raise ValueError(f"t_degree must be -1 (no tail) or a degree >= 0, got {self.t_degree}")
        if not all(np.isfinite(c) and c >= 0.0 for c in self.attenuation):
            raise ValueError(f"attenuation constants must be finite and >= 0, got {self.attenuation}")
        if self.target_face < 1 or self.work_face < 0:
            raise ValueError(f"target_face must be >= 1 and work_face >= 0, got {self.target_face}, {self.work_face}")
        if self.lights < 0 or not (self.light_threshold > 0 and 0 < self.light_radius <= 180
                                       and 0 <= self.light_min_share < 1):
            raise ValueError(f"lights must be >= 0, light_threshold > 0, light_radius in (0, 180] degrees and "
                             f"light_min_share in [0, 1), got {self.lights}, {self.light_threshold}, "
                             f"{self.light_radius}, {self.light_min_share}")
        if (len(self.p_alpha_degrees) > MAX_ALPHA_ORDERS or any(d < 0 for d in self.p_alpha_degrees)
                or self.q_alpha_degree == 0 or self.q_alpha_degree < -1):
            raise ValueError(f"p_alpha_degrees must be at most {MAX_ALPHA_ORDERS} degrees >= 0 and q_alpha_degree -1 "
                             f"(none) or >= 1, got {self.p_alpha_degrees}, {self.q_alpha_degree}")
        if not (np.isfinite(self.alpha_emphasis) and 0.0 <= self.alpha_emphasis_knee <= 1.0):
            raise ValueError(f"alpha_emphasis must be finite and alpha_emphasis_knee in [0, 1], got "
                             f"{self.alpha_emphasis}, {self.alpha_emphasis_knee}")
        if lobe_problem(self.p_lobe):
            raise ValueError(f"p_lobe {lobe_problem(self.p_lobe)}")
        n_t = num_coefficients(self.t_degree) if self.t_degree >= 0 else 0
        n_coeffs = (num_coefficients(self.p_degree) + num_coefficients(self.q_degree) + n_t
                    + sum(alpha_term_counts(self.p_alpha_degrees, self.q_alpha_degree)))
        if self.samples < MIN_SAMPLES_PER_COEFFICIENT * n_coeffs:
            raise ValueError(
                f"samples={self.samples} is too few for degrees {self.p_degree}/{self.q_degree}/"
                f"{self.t_degree} and alpha terms {self.p_alpha_degrees}/{self.q_alpha_degree} "
                f"({n_coeffs} coefficients a channel: at least {MIN_SAMPLES_PER_COEFFICIENT * n_coeffs} samples)")

    @property
    def attenuation(self) -> tuple[float, float, float]:
        """``(c_p, c_q, c_t)``, as stored on a probe."""
        return (self.p_attenuation, self.q_attenuation, self.t_attenuation)

    @classmethod
    def preset(cls, name: str) -> "FitSettings":
        """Named settings: ``"default"`` (measured) or ``"talk"`` (the talk's model)."""
        if name not in PRESETS:
            raise ValueError(f"unknown fit preset {name!r}; choose one of {sorted(PRESETS)}")
        return PRESETS[name]

    @classmethod
    def from_record(cls, record: dict) -> "FitSettings":
        """The settings a layer's ``customLayerData["usdShExp"]["fit"]`` records.

        A field that an older layer does not record did not exist when it was
        baked, so it takes the value the fit had then, the :data:`TALK`
        model's (no tail, ``c = 1/2``); unknown fields are an error.
        """
        unknown = set(record) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown fit settings {sorted(unknown)} (a newer usd-shexp wrote this layer?)")
        kinds = {"alpha_range": float, "p_alpha_degrees": int, "p_lobe": float}  # JSON lists -> tuples
        values = {k: tuple(kinds[k](x) for x in v) if k in kinds else v for k, v in record.items()}
        return replace(TALK, **values)


#: The talk's model (HPG 2025): Lp 4, Lq 2, g_l = exp(-l (l+1) alpha / 2), no tail factor.
TALK = FitSettings(
    p_degree=4, q_degree=2, alpha_range=(0.25, 1.0), samples=2048, target_face=32, refine_steps=5, reweight_power=0.5,
    t_degree=-1, p_attenuation=TALK_ATTENUATION, q_attenuation=TALK_ATTENUATION, t_attenuation=TALK_ATTENUATION,
    alpha_emphasis=0.0, lights=0, p_alpha_degrees=(), q_alpha_degree=-1, p_lobe=NO_LOBE, alpha_emphasis_knee=0.0,
    work_face=0)
PRESETS = {"default": FitSettings(), "talk": TALK}


__all__ = ["FitSettings", "TALK", "PRESETS", "MIN_SAMPLES_PER_COEFFICIENT", "MAX_ALPHA_ORDERS"]
