"""What an ideal renderer draws for a separated light: a uniform disc through the reference's GGX BRDF.

For a :class:`usd_shexp.fitting.light_separation.SeparatedLight` of direction ``d``,
half-angle ``theta`` and radiance ``L`` (power ``P = L Omega``)::

    E0(n, v, alpha) = int_disc L D V max(n.l, 0) dl
    E1(n, v, alpha) = int_disc L D V (1 - v.h)^5 max(n.l, 0) dl
    E = F0 E0 + (1 - F0) E1

by product quadrature of the disc (:func:`disc_nodes`: Gauss-Legendre in
``mu = cos`` of the angle to ``d`` over ``[cos theta, 1]``, ``RADIAL_NODES``
nodes, times ``AZIMUTH_NODES`` midpoints in azimuth; ``dl = dmu dphi``),
summed by the compiled integrand of :mod:`usd_shexp.baselines.reference`
(:func:`usd_shexp.baselines.quadrature_kernel.texel_terms`, in float64): the same D, V
and Schlick weight, not a second BRDF.  A delta light (``angle = 0``) is one
node of weight ``E_n``, the point form ``E_n D V max(n.l, 0)``.  Converges to
the point form as ``theta -> 0`` (``O(theta^2)``) and matches exact texel
quadrature of an environment holding the disc (``tests/test_light_separation.py``).
"""

from __future__ import annotations

import numpy as np

from usd_shexp.fitting.light_separation import SeparatedLight
from usd_shexp.model.probe import broadcast_inputs
from usd_shexp.baselines.quadrature_kernel import texel_terms
from usd_shexp.model.sampling import tangent_frames

#: Disc quadrature nodes: Gauss-Legendre in cos (radial) x midpoint in azimuth.
RADIAL_NODES, AZIMUTH_NODES = 16, 32


def disc_nodes(light: SeparatedLight, radial: int = RADIAL_NODES, azimuth: int = AZIMUTH_NODES):
    """Quadrature of the disc: directions ``(K, 3)`` and ``L dw`` weights ``(K, 3)`` (sum: ``power``).

    ``cos`` of the angle to ``d``: Gauss-Legendre on ``[cos theta, 1]``;
    azimuth: ``azimuth`` midpoints; ``dw = dcos dphi``.  A delta light is one
    node of weight ``E_n``.
    """
    if light.solid_angle <= 0:
        return light.direction[None].copy(), light.power[None].copy()
    c0 = np.cos(light.half_angle)
    g, w = np.polynomial.legendre.leggauss(radial)
    mu = c0 + (1.0 - c0) * 0.5 * (g + 1.0)
    wmu = (1.0 - c0) * 0.5 * w
    phi = (np.arange(azimuth) + 0.5) * (2.0 * np.pi / azimuth)
    s = np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
    (t1,), (t2,) = tangent_frames(light.direction[None])
    dirs = (s[:, None, None] * (np.cos(phi)[None, :, None] * t1 + np.sin(phi)[None, :, None] * t2)
            + mu[:, None, None] * light.direction).reshape(-1, 3)
    dw = np.repeat(wmu, azimuth) * (2.0 * np.pi / azimuth)
    return dirs, dw[:, None] * light.radiance[None, :]


def light_terms(light: SeparatedLight, n, v, alphas, radial: int = RADIAL_NODES, azimuth: int = AZIMUTH_NODES):
    """``[(E0, E1), ...]`` of the light for each scalar alpha in ``alphas``: ``(N, 3)`` float64 each.

    ``n, v``: ``(N, 3)`` unit vectors.  The integrand is
    :func:`usd_shexp.baselines.quadrature_kernel.texel_terms` (that of the reference),
    in float64, over :func:`disc_nodes`.
    """
    n, v, _, _ = broadcast_inputs(n, v, 1.0, None)
    alphas = [float(a) for a in alphas]
    dirs, lw = disc_nodes(light, radial, azimuth)
    a2 = np.repeat(np.square(np.asarray(alphas, np.float64))[:, None], n.shape[0], axis=1)
    e0 = np.empty((len(alphas), n.shape[0], 3))
    e1 = np.empty_like(e0)
    texel_terms(np.ascontiguousarray(n), np.ascontiguousarray(v), a2, np.ascontiguousarray(dirs),
                np.ascontiguousarray(lw), e0, e1)
    return [(e0[i], e1[i]) for i in range(len(alphas))]


def light_reflectance(light: SeparatedLight, n, v, alpha: float, f0=None) -> np.ndarray:
    """What an ideal renderer draws for ``light``: E0 (``f0`` None) or ``F0 E0 + (1 - F0) E1``, ``(N, 3)``.

    ``alpha``: scalar GGX alpha; ``f0``: scalar, RGB or ``(N, 3)``.
    """
    n, v, _, f0 = broadcast_inputs(n, v, 1.0, f0)
    ((e0, e1),) = light_terms(light, n, v, [alpha])
    return e0 if f0 is None else f0 * e0 + (1.0 - f0) * e1


__all__ = ["disc_nodes", "light_terms", "light_reflectance", "RADIAL_NODES", "AZIMUTH_NODES"]
