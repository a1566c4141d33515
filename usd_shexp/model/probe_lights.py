"""Probe lights: a capture's brightest sources, kept on the probe as small disc lights.

A sharp, bright source (a sun, a lamp, a window seen from the probe) is what
an SH exponential of a few bands represents worst: the GGX-filtered peak is
narrow and its tails are long.  A light drawn through the BRDF is exact for
it at any view.  So before the fit, up to ``count`` peaks are split off the
capture (:func:`usd_shexp.fitting.light_separation.extract_lights`, which repeats
:func:`~usd_shexp.fitting.light_separation.separate_peak` on the residual: texels
above ``threshold`` x the mean luminance within ``radius`` degrees of the
smoothed brightest one are clamped to the threshold, and the excess is the
light), SHE is fitted to the residual, and the probe stores each light as 7
floats, ``[d_x, d_y, d_z, P_r, P_g, P_b, angle]``: its unit direction ``d``
(excess-weighted mean, toward the light), its power ``P = sum_t X_t w_t``
(RGB, radiance x sr; the integral of the excess over its solid angle) and
its angular diameter in degrees (the uniform disc with the excess's mean
cosine about ``d``, :func:`usd_shexp.fitting.light_separation.disc_of`; UsdLux's
``DistantLight`` ``inputs:angle`` convention; 0 is a point light).

A probe with lights reconstructs (per colour channel), with the disc's
:data:`NODES` = 12 nodes ``l_kj`` (below), each carrying ``P_k / 12``::

    E0_hat += sum_k sum_j P_k / 12  D(n.h_kj) V(n.v, n.l_kj) max(n.l_kj, 0)
    E1_hat += sum_k sum_j P_k / 12  D(n.h_kj) V(n.v, n.l_kj) max(n.l_kj, 0) (1 - v.h_kj)^5
    h_kj = normalize(v + l_kj)

the GGX BRDF (``D``, ``V`` and Schlick's weight of :mod:`usd_shexp.model.brdf`) of
the disc by a fixed product rule: two Gauss-Legendre nodes in ``mu``, the
cosine of the angle to ``d``, over ``[cos theta, 1]`` (``theta`` = angle / 2),
``mu_i = c + (1 - c) (1 -+ 1/sqrt 3) / 2`` with ``c = cos theta``, times six
azimuth midpoints ``phi_j = (j + 1/2) pi / 3`` in the frame
:func:`usd_shexp.model.sampling.tangent_frames` of ``d``: ``l = sqrt(1 - mu^2)
(cos phi t1 + sin phi t2) + mu d``.  All twelve weights are equal (the
Gauss-Legendre weights of two nodes are equal, as are the midpoints'), so
each node is a directional light of ``P / 12``; for ``angle = 0`` every node
is ``d`` and the light is the point form ``P D V max(n.d, 0)``.  Measured on
the QA protocol (three HDRIs, 6 lights each, discs 3 to 14 degrees wide):
the point form's own error reached 1.08 x split-sum's at alpha 0.25 in the
studio HDRI, the 12-node disc 0.038 x (the exact disc, 512 nodes: 0.035 x).
"""

from __future__ import annotations

import numpy as np

from usd_shexp.model.brdf import ggx_d, schlick_weight, smith_v
from usd_shexp.model.sampling import tangent_frames

#: Floats a light takes in a probe record: direction xyz, power rgb, angular diameter (degrees).
LIGHT_FLOATS = 7
#: The disc rule: Gauss-Legendre nodes in mu (unit interval) x azimuth midpoints; 12 equal-weight nodes.
RADIAL = (0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0))
AZIMUTHS = 6
NODES = len(RADIAL) * AZIMUTHS


def as_rows(lights, dtype=np.float32) -> np.ndarray:
    """``lights`` as ``(k, 7)`` ``dtype``; rows of 6 (probes written before lights had an angle) get angle 0."""
    lights = np.asarray(lights, dtype=dtype)
    if lights.size == 0:
        return np.zeros((0, LIGHT_FLOATS), dtype)
    if lights.ndim == 2 and lights.shape[1] == LIGHT_FLOATS - 1:
        lights = np.concatenate([lights, np.zeros((len(lights), 1), dtype)], axis=1)
    return np.ascontiguousarray(lights.reshape(-1, LIGHT_FLOATS))


def join_lights(directions: np.ndarray, powers: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``(k, 7)`` float32 rows ``[d, P, angle]`` from ``(k, 3)``, ``(k, 3)``, ``(k,)``; empty ``angles``: point lights."""
    if not len(angles):
        angles = np.zeros(len(directions), np.float32)
    return np.concatenate([directions, powers, np.asarray(angles, np.float32)[:, None]], axis=1).astype(np.float32)


def disc_directions(direction: np.ndarray, angle: float) -> np.ndarray:
    """The :data:`NODES` unit node directions ``(12, 3)`` of a disc light (module docstring)."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    d = d / np.linalg.norm(d)
    c = np.cos(np.radians(float(angle)) / 2.0)
    mu = c + (1.0 - c) * np.asarray(RADIAL)  # (2,), the far node first
    s = np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
    phi = (np.arange(AZIMUTHS) + 0.5) * (2.0 * np.pi / AZIMUTHS)
    (t1,), (t2,) = tangent_frames(d[None])
    ring = np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2  # (6, 3)
    return (s[:, None, None] * ring[None] + mu[:, None, None] * d).reshape(-1, 3)


def light_terms(lights: np.ndarray, n: np.ndarray, v: np.ndarray, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(E0, E1)`` of the disc lights, ``(N, 3)`` float64 each (module docstring).

    ``lights (k, 7)`` (or ``(k, 6)``: point lights); ``n, v (N, 3)`` unit; ``alpha (N,)``.  Directions
    are normalised first (a float16-stored one is unit only to about 5e-4).
    """
    e0 = np.zeros(n.shape[:-1] + (3,))
    e1 = np.zeros_like(e0)
    nv = np.clip(np.sum(n * v, axis=-1), 0.0, 1.0)
    for light in as_rows(lights, np.float64):
        if not np.any(light[:3]):  # a padding row (all zero) of an engine buffer's light block
            continue
        if light[6] > 0.0:
            nodes, power = disc_directions(light[:3], light[6]), light[3:6] / NODES
        else:  # a point light: the twelve nodes coincide
            nodes, power = light[None, :3] / np.linalg.norm(light[:3]), light[3:6]
        for d in nodes:
            h = v + d
            h /= np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-300)
            nl = np.clip(n @ d, 0.0, 1.0)
            w = ggx_d(np.sum(n * h, axis=-1), alpha) * smith_v(nv, nl, alpha) * nl
            e0 += w[:, None] * power
            e1 += (w * schlick_weight(h @ d))[:, None] * power
    return e0, e1
