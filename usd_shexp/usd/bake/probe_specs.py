"""A `ShExpProbe` as ``Sdf`` prim specs: the bake's layer writer authors thousands of probes in one change block.

:func:`author_spec` authors on an ``Sdf.PrimSpec`` exactly what
:func:`usd_shexp.usd.probe_io.write_probe` authors on a prim (the same
:func:`~usd_shexp.usd.probe_io.probe_values`); :func:`read_spec` reads a
spec's own opinions back (no composition).
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf

from usd_shexp.model.probe import ShExpProbe
from usd_shexp.model.probe_lights import join_lights
from usd_shexp.usd.probe_io import (
    ALPHA_RANGE,
    CAPTURE,
    COLOR_ATTRIBUTES,
    FIT_ERROR,
    FIT_SAMPLES,
    FIT_SEED,
    LIGHT_ANGLES,
    LIGHT_DIRECTIONS,
    LIGHT_POWERS,
    MODEL_FALLBACKS,
    P,
    P_ALPHA,
    P_ALPHA_DEGREES,
    P_ATTENUATION,
    P_DEGREE,
    Q,
    Q_ALPHA,
    Q_ALPHA_DEGREE,
    P_LOBE,
    Q_ATTENUATION,
    Q_DEGREE,
    T,
    T_ATTENUATION,
    T_DEGREE,
    probe_values,
)


def author_spec(spec, probe: ShExpProbe, capture: str | None = None) -> None:
    """Author on ``spec`` (an ``Sdf.PrimSpec``) the attributes :func:`write_probe` authors.

    Same names, types, variability and ``colorSpace`` metadata as
    :func:`write_probe`, from the same :func:`probe_values`; ``capture``
    (an asset path as it should be authored) replaces ``probe.extra``.  The
    caller adds ``ShExpLightProbeAPI`` to the spec's ``apiSchemas``.
    """
    extra = {} if capture is None else {"capture": capture}
    for name, type_name, value, variability, _ in probe_values(probe, spec, extra=extra):
        attr = Sdf.AttributeSpec(spec, name, type_name, variability, False)
        attr.default = Gf.Vec2f(*value) if type_name == Sdf.ValueTypeNames.Float2 else value
        if name in COLOR_ATTRIBUTES:
            attr.SetInfo("colorSpace", probe.color_space)


def _spec_value(spec, name: str):
    attr = spec.attributes.get(name) if spec else None
    return None if attr is None else attr.default


def _spec_lights(value) -> np.ndarray:
    """``(k, 7)`` lights from a spec's values (angles 0 where ``shexp:lightAngles`` is empty)."""
    arrays = [np.asarray(value(n) or [], dtype=np.float32).reshape(-1, 3) for n in (LIGHT_DIRECTIONS, LIGHT_POWERS)]
    return join_lights(*arrays, np.asarray(value(LIGHT_ANGLES) or [], dtype=np.float32).reshape(-1))


def read_spec(spec) -> tuple[ShExpProbe, str | None]:
    """``(probe, capture asset path or None)`` from an ``Sdf.PrimSpec`` :func:`author_spec` wrote.

    Reads the spec's own opinions only (no composition, no schema
    fallbacks but those of the model attributes and lights added after the
    first release).  Raises ``ValueError``/``TypeError``/``KeyError`` when a value is
    missing or malformed.
    """
    value = lambda name: _spec_value(spec, name)  # noqa: E731
    model = lambda name: MODEL_FALLBACKS[name] if value(name) is None else value(name)  # noqa: E731
    fit_error = float(value(FIT_ERROR))
    capture = value(CAPTURE)
    probe = ShExpProbe(
        p=np.asarray(value(P), dtype=np.float32).reshape(-1, 3),
        q=np.asarray(value(Q), dtype=np.float32).reshape(-1, 3),
        p_degree=int(value(P_DEGREE)),
        q_degree=int(value(Q_DEGREE)),
        t=np.asarray(value(T) or [], dtype=np.float32).reshape(-1, 3),
        t_degree=int(model(T_DEGREE)),
        lights=_spec_lights(value),
        p_alpha=np.asarray(value(P_ALPHA) or [], dtype=np.float32).reshape(-1, 3),
        p_alpha_degrees=tuple(int(d) for d in model(P_ALPHA_DEGREES)),
        q_alpha=np.asarray(value(Q_ALPHA) or [], dtype=np.float32).reshape(-1, 3),
        q_alpha_degree=int(model(Q_ALPHA_DEGREE)),
        attenuation=tuple(float(model(n)) for n in (P_ATTENUATION, Q_ATTENUATION, T_ATTENUATION)),
        p_lobe=tuple(float(x) for x in model(P_LOBE)),
        alpha_range=tuple(float(x) for x in value(ALPHA_RANGE)),
        color_space=str(spec.attributes[P].GetInfo("colorSpace")),
        samples=int(value(FIT_SAMPLES)),
        seed=int(value(FIT_SEED)),
        fit_error=float("nan") if fit_error < 0 else fit_error,
    )
    return probe, (capture.path if capture else None)


__all__ = ["author_spec", "read_spec"]
