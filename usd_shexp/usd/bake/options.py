"""What a bake is asked to do: :class:`BakeOptions` (the flags of ``usd-shexp bake``) and :func:`check`.

:func:`check` refuses, before anything is read, the options no bake can run
with (one :class:`usd_shexp.usd.bake.guard.BakeInputError` line, CLI exit 2)
and gives the fit's :class:`FitSettings`.  :data:`RUN_OPTIONS` change where or
how a bake runs, never its result: they are left out of the layer's record
and of the probes' fingerprints.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from usd_shexp.fitting.fit import FitSettings
from usd_shexp.settings import problems, setting
from usd_shexp.usd.bake.guard import BakeInputError
from usd_shexp.usd.bake.separate import SEPARATE_MODES

#: Options that change where or how a bake runs, never its result (left out of the layer's record).
RUN_OPTIONS = ("jobs", "strict", "incremental", "scheduler")


#: Environment sources of a bake (``--capture``).
CAPTURE_MODES = ("auto", "file", "dome", "raycast")


@dataclass(frozen=True)
class BakeOptions:
    """Settings of one bake (the CLI flags of ``usd-shexp bake``, built from these fields' metadata).

    ``time``: bake time code (None: the default time); ``capture_size``: face
    of ray-cast and resampled captures.  The fit's settings are stated once,
    in :class:`FitSettings`: ``fit_preset`` names one of its presets
    (``"default"``, the measured one, or ``"talk"``), and ``p_degree``,
    ``q_degree``, ``t_degree``, ``alpha_range``, ``fit_samples`` (its
    ``samples``), ``target_face`` and ``probe_lights`` (its ``lights``)
    override the preset where they are not None; ``seed`` is the bake's base seed, also the fit's;
    ``chunk_size``: probes per chunk (captured and fitted together);
    ``incremental``: re-use unchanged probes of an earlier bake of this
    output; ``scheduler``: a Dask scheduler address (``tcp://host:8786``) to
    run the chunks on instead of ``jobs`` local processes;
    ``separate_lights``: what is kept out of the probes as lights
    (:mod:`usd_shexp.usd.bake.separate`).  Each field with
    a ``help`` in its metadata is a CLI option, with
    its ``minimum`` checked by :meth:`problems` (:mod:`usd_shexp.settings`).
    """

    capture: str = setting("auto", "environment source: the authored capture file, the DomeLight, or a ray-cast "
                            "render", choices=CAPTURE_MODES)
    capture_size: int = setting(64, "cube-map face size of written captures", 1)
    bounces: int = setting(1, "diffuse bounces of ray-cast captures", 0)
    supersample: int = setting(2, "rays per texel edge of ray-cast captures", 1)
    p_degree: int | None = None
    q_degree: int | None = None
    alpha_range: tuple[float, float] | None = None
    seed: int = setting(0, "base seed (per-probe seeds derive from it and the prim path)")
    fit_samples: int | None = None
    target_face: int | None = None
    chunk_size: int = setting(32, "probes captured and fitted together (fixes the result; independent of --jobs)", 1)
    jobs: int = setting(1, "worker processes (0: run in this process)", 0, flags=("-j", "--jobs"))
    strict: bool = setting(False, "stop at the first failed probe and write nothing")
    time: float | None = setting(None, "bake time code (default: the default time)")
    incremental: bool = setting(False, "re-use every probe of an earlier (or interrupted) bake of OUT whose inputs "
                                 "are unchanged")
    scheduler: str | None = setting(None, "run the chunks on a Dask distributed cluster (e.g. tcp://host:8786) "
                                     "instead of --jobs", metavar="ADDRESS")
    t_degree: int | None = None
    fit_preset: str = "default"
    probe_lights: int | None = None
    separate_lights: str = setting("none", "keep lights out of the probes for the renderer to draw as lights: the "
                                   "stage's DistantLights, the strongest peak of the dome or image capture, or both "
                                   "(recorded in the layer's customLayerData usdShExp:separatedLights)",
                                   choices=SEPARATE_MODES)

    def problems(self) -> list[str]:
        """One message per setting below its ``minimum`` (:func:`usd_shexp.settings.problems`)."""
        return problems(self)

    def fit_settings(self) -> FitSettings:
        """The preset with this bake's overrides (``ValueError`` for an unknown preset)."""
        overrides = {"p_degree": self.p_degree, "q_degree": self.q_degree, "t_degree": self.t_degree,
                     "samples": self.fit_samples, "target_face": self.target_face, "lights": self.probe_lights}
        overrides = {k: int(v) for k, v in overrides.items() if v is not None}
        if self.alpha_range is not None:
            overrides["alpha_range"] = (float(self.alpha_range[0]), float(self.alpha_range[1]))
        return replace(FitSettings.preset(self.fit_preset), seed=self.seed, **overrides)


def check(options: BakeOptions) -> FitSettings:
    """The fit settings of ``options``, or :class:`BakeInputError` naming the option no bake can run with."""
    if options.capture not in CAPTURE_MODES:
        raise BakeInputError(f"--capture must be one of {', '.join(CAPTURE_MODES)}, got {options.capture!r}")
    try:
        fit_settings = options.fit_settings()
    except ValueError as exc:  # an unknown preset
        raise BakeInputError(str(exc)) from None
    lo, hi = fit_settings.alpha_range
    if not (0.0 < lo < hi <= 1.0):
        raise BakeInputError(f"--alpha-range must satisfy 0 < lo < hi <= 1, got {lo} {hi}")
    if options.chunk_size < 1:
        raise BakeInputError(f"--chunk-size must be >= 1, got {options.chunk_size}")
    if options.separate_lights not in SEPARATE_MODES:
        raise BakeInputError(f"--separate-lights must be one of {', '.join(SEPARATE_MODES)}, "
                             f"got {options.separate_lights!r}")
    return fit_settings


__all__ = ["BakeOptions", "check", "CAPTURE_MODES", "RUN_OPTIONS"]
