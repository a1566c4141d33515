"""The exponents a SHE shader takes ``exp()`` of, over the QA sphere samples (the shader-range check's numbers).

A shader evaluates ``exp(log PQ)`` (the normalised reflected radiance,
:meth:`usd_shexp.model.probe.ShExpProbe.log_radiance`) before multiplying by the
DFG terms, so it overflows when ``log PQ > log(max)`` and flushes to zero
below ``log(smallest normal)`` (:data:`LOG_RANGE`; float32: (-87.34, 88.72),
float16: (-9.70, 11.09)).  Probe lights are not exponentiated (a light's
power is a plain RGB factor), so they do not enter these numbers.  Used by
:func:`usd_shexp.usd.validators.check_shader_range`; no ``pxr``.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from usd_shexp.model.probe import ShExpProbe, design_matrix, reflect_frame, tail_matrix
from usd_shexp.qa.protocol import sphere_views

#: ``log`` of the largest finite value and of the smallest normal value.
LOG_RANGE = {
    dtype: (math.log(float(np.finfo(dtype).tiny)), math.log(float(np.finfo(dtype).max)))
    for dtype in ("float16", "float32")
}
#: Sphere-render resolution of the shader-range check (14 views, ~730 samples per alpha).
RANGE_RESOLUTION = 8


@lru_cache(maxsize=16)
def _range_design(model: tuple, alpha_count: int) -> np.ndarray:
    """Design matrix ``(alpha_count * N, K)`` of the QA sphere samples at alphas across the range.

    ``model``: :func:`_model_key`.  Probe-independent (the model's degrees,
    range and constants only), so built once for every probe that shares them.
    """
    p_degree, q_degree, alpha_range, attenuation, p_alpha_degrees, q_alpha_degree, p_lobe = model
    views = sphere_views(RANGE_RESOLUTION)
    r, h, _ = reflect_frame(views.n, views.v)
    return np.concatenate([
        design_matrix(r, h, np.full(len(r), a), p_degree, q_degree, *attenuation, p_alpha_degrees, q_alpha_degree,
                      alpha_range, p_lobe)
        for a in np.linspace(*alpha_range, alpha_count)
    ])


def _model_key(probe: ShExpProbe) -> tuple:
    return (probe.p_degree, probe.q_degree, tuple(probe.alpha_range), tuple(probe.attenuation[:2]),
            tuple(probe.p_alpha_degrees), probe.q_alpha_degree, tuple(probe.p_lobe))


@lru_cache(maxsize=16)
def _range_tail_design(t_degree: int, alpha_range: tuple[float, float], alpha_count: int, c_t: float) -> np.ndarray:
    """Tail-factor design ``(alpha_count * N, (Lt+1)^2)`` at the samples of :func:`_range_design`."""
    views = sphere_views(RANGE_RESOLUTION)
    r, _, _ = reflect_frame(views.n, views.v)
    return np.concatenate([tail_matrix(r, np.full(len(r), a), t_degree, c_t) for a in np.linspace(*alpha_range, alpha_count)])


def log_radiance_extent(probe: ShExpProbe, alpha_count: int = 4) -> tuple[float, float]:
    """(min, max) of the exponents a shader takes ``exp()`` of, over the QA sphere samples and
    ``alpha_count`` alphas across the fitted range.

    The min is that of ``log PQ`` (what :meth:`ShExpProbe.log_radiance` computes); the max also
    covers, with a tail block, ``log T`` and ``log PQ T``.  A tail factor that underflows only
    removes the (then negligible) tail term ``B PQ T``, but one that overflows breaks the shader.
    """
    design = _range_design(_model_key(probe), alpha_count)
    log = design @ np.concatenate([probe.p, probe.q, probe.p_alpha, probe.q_alpha]).astype(np.float64)
    hi = log.max()
    if probe.t_degree >= 0:
        tail = _range_tail_design(probe.t_degree, tuple(probe.alpha_range), alpha_count, probe.attenuation[2])
        log_t = tail @ probe.t.astype(np.float64)
        hi = max(hi, log_t.max(), (log + log_t).max())
    return float(log.min()), float(hi)
