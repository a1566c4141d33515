"""Real spherical harmonics and the von Mises-Fisher band attenuation.

Convention (binding for every coefficient the project stores):

* index ``i = l*l + l + m`` with ``m`` in ``[-l, l]``; ``(L+1)^2`` functions
  up to degree ``L``;
* polar axis +Z, ``theta`` from +Z, ``phi`` from +X toward +Y, evaluated in
  Cartesian form on unit vectors ``(x, y, z)``;
* no Condon-Shortley phase (the usual graphics convention):

      Y_l^m  = sqrt(2) K_l^m P_l^|m|(z) cos(m phi)    m > 0
      Y_l^0  =         K_l^0 P_l^0(z)
      Y_l^m  = sqrt(2) K_l^m P_l^|m|(z) sin(|m| phi)  m < 0
      K_l^m  = sqrt((2l+1)/(4 pi) (l-|m|)! / (l+|m|)!)

  so that ``Y_1^-1, Y_1^0, Y_1^1 = sqrt(3/(4 pi)) (y, z, x)``.  In terms of
  scipy's complex harmonics (which include the phase ``(-1)^m``),
  ``Y_l^m = sqrt(2) (-1)^m Re Y_l^m`` for ``m > 0`` and
  ``sqrt(2) (-1)^m Im Y_l^|m|`` for ``m < 0``.

The functions are orthonormal on the unit sphere.
"""

from __future__ import annotations

from math import lgamma, exp, pi, sqrt

import numpy as np


def num_coefficients(degree: int) -> int:
    """Number of real SH functions up to and including ``degree``: (L+1)^2."""
    if degree < 0:
        raise ValueError(f"SH degree must be >= 0, got {degree}")
    return (degree + 1) ** 2


def band_of_index(count: int) -> np.ndarray:
    """Band ``l`` of each of the first ``count`` SH indices, shape ``(count,)``."""
    return np.floor(np.sqrt(np.arange(count))).astype(np.int64)


def _normalisation(l: int, m: int) -> float:
    am = abs(m)
    return sqrt((2 * l + 1) / (4 * pi) * exp(lgamma(l - am + 1) - lgamma(l + am + 1)))


def real_sh(degree: int, d: np.ndarray) -> np.ndarray:
    """Real SH basis up to ``degree`` at unit directions ``d``.

    ``d``: ``[..., 3]`` unit vectors.  Returns ``[..., (degree+1)^2]`` float64.
    Uses the scaled associated-Legendre recurrence on ``z`` and
    ``(x + i y)^m`` for the azimuthal part, so no trigonometry is evaluated.
    """
    if degree > 30:
        raise ValueError(f"real_sh is numerically stable up to degree 30; got {degree}")
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = np.empty(d.shape[:-1] + (num_coefficients(degree),), dtype=np.float64)
    c_m, s_m = np.ones_like(x), np.zeros_like(x)  # Re, Im of (x + i y)^m
    p_mm = np.ones_like(z)  # P_m^m / sin^m(theta) = (2m-1)!!, no phase
    for m in range(degree + 1):
        if m > 0:
            c_m, s_m = c_m * x - s_m * y, c_m * y + s_m * x
            p_mm = p_mm * (2 * m - 1)
        p_prev, p_cur = None, p_mm
        for l in range(m, degree + 1):
            if l == m + 1:
                p_prev, p_cur = p_cur, z * (2 * m + 1) * p_mm
            elif l > m + 1:
                p_prev, p_cur = p_cur, ((2 * l - 1) * z * p_cur - (l + m - 1) * p_prev) / (l - m)
            k = _normalisation(l, m)
            if m == 0:
                out[..., l * l + l] = k * p_cur
            else:
                out[..., l * l + l + m] = sqrt(2.0) * k * p_cur * c_m
                out[..., l * l + l - m] = sqrt(2.0) * k * p_cur * s_m
    return out


#: The talk's attenuation constant: ``g_l = exp(-l (l+1) alpha / 2)``.
TALK_ATTENUATION = 0.5


def vmf_attenuation(count: int, alpha: np.ndarray | float, c: float = TALK_ATTENUATION) -> np.ndarray:
    """Band attenuation ``g_l(alpha; c) = exp(-l (l+1) c alpha)`` per SH index.

    With ``c = 1/2`` (the talk's model) these are the SH coefficients of a
    von Mises-Fisher lobe of concentration ``kappa = 1/alpha``, which fall off
    as ``exp(-l(l+1) / (2 kappa))`` for large kappa.  Smaller ``c`` attenuates
    the higher bands less (a fitted setting, see :mod:`usd_shexp.fit`).
    ``alpha``: scalar or ``[...]``.  Returns ``[..., count]``.
    """
    l = band_of_index(count).astype(np.float64)
    a = np.asarray(alpha, dtype=np.float64)[..., None]
    return np.exp(-float(c) * l * (l + 1.0) * a)
