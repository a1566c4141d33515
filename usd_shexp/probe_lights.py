"""Probe lights: a capture's brightest sources, kept on the probe as point lights.

A sharp, bright source (a sun, a lamp, a window seen from the probe) is what
an SH exponential of a few bands represents worst: the GGX-filtered peak is
narrow and its tails are long.  A point light drawn through the BRDF is
exact for it at any view.  So before the fit, up to ``count`` peaks are
split off the capture (:func:`usd_shexp.light_separation.extract_lights`,
which repeats :func:`~usd_shexp.light_separation.separate_peak` on the
residual: texels above ``threshold`` x the mean luminance within
``radius`` degrees of the smoothed brightest one are clamped to the
threshold, and the excess is the light), SHE is fitted to the residual, and the
probe stores each light as 6 floats, ``[d_x, d_y, d_z, P_r, P_g, P_b]``:
its unit direction ``d`` (excess-weighted mean, toward the light) and its
power ``P = sum_t X_t w_t`` (RGB, radiance x sr; the integral of the
excess over its solid angle).

A probe with lights reconstructs (per colour channel)::

    E0_hat += sum_k P_k D(n.h_k) V(n.v, n.d_k) max(n.d_k, 0)
    E1_hat += sum_k P_k D(n.h_k) V(n.v, n.d_k) max(n.d_k, 0) (1 - v.h_k)^5
    h_k = normalize(v + d_k)

the GGX BRDF of a directional light of illuminance ``P`` (``D``, ``V``
and Schlick's weight of :mod:`usd_shexp.brdf`), so a material with ``F0``
gets ``F0 E0 + (1 - F0) E1`` of the light exactly as from a renderer's
directional light.  The point form replaces the disc the excess covers:
measured on the QA protocol (three HDRIs, the peaks 2 to 17 degrees wide),
it matches the exact disc to within 1 % of the MSE at alpha >= 0.25.
"""

from __future__ import annotations

import numpy as np

from .brdf import ggx_d, schlick_weight, smith_v

#: Floats a light takes in a probe record: direction xyz, power rgb.
LIGHT_FLOATS = 6


def light_terms(lights: np.ndarray, n: np.ndarray, v: np.ndarray, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(E0, E1)`` of the point lights, ``(N, 3)`` float64 each (module docstring).

    ``lights (k, 6)``; ``n, v (N, 3)`` unit; ``alpha (N,)``.
    """
    e0 = np.zeros(n.shape[:-1] + (3,))
    e1 = np.zeros_like(e0)
    nv = np.clip(np.sum(n * v, axis=-1), 0.0, 1.0)
    for light in np.asarray(lights, dtype=np.float64).reshape(-1, LIGHT_FLOATS):
        d, power = light[:3], light[3:]
        h = v + d
        h /= np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-300)
        nl = np.clip(n @ d, 0.0, 1.0)
        w = ggx_d(np.sum(n * h, axis=-1), alpha) * smith_v(nv, nl, alpha) * nl
        e0 += w[:, None] * power
        e1 += (w * schlick_weight(h @ d))[:, None] * power
    return e0, e1
