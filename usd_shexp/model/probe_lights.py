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

A probe with lights reconstructs (per colour channel) each disc light of
power ``P``, direction ``d`` and half-angle ``theta`` (``c = cos theta``,
solid angle ``Omega = 2 pi (1 - c)``) from two nodes ``l_+, l_-``::

    E0_hat += P / Omega  I(n.d, theta)  [sum_+- 1/2 D(n.h_+-)]  [sum_+- 1/2 V(n.v, nu_+-)]
    E1_hat += P / Omega  I(n.d, theta)  [sum_+- 1/2 D(n.h_+-) (1 - l_+-.h_+-)^5]  [sum_+- 1/2 V(n.v, nu_+-)]
    h_+- = normalize(v + l_+-)

the GGX ``D``, ``V`` and Schlick weight of :mod:`usd_shexp.model.brdf` with the
cosine factored out: ``I = integral over the disc of max(n.l, 0) dl``, in
closed form with the horizon's clipping (:func:`clipped_cosine`, the
illuminance of a uniform spherical cap: Snyder 1996, as in Lagarde and de
Rousiers 2014, "Moving Frostbite to PBR", eq. 17-20), so a disc sinking
below the horizon fades exactly.  The nodes, with ``t`` the unit tangent of
``d`` toward ``n`` (``n - (n.d) d``, of length ``tau``; the frame's ``t1`` of
:func:`usd_shexp.model.sampling.tangent_frames` when ``tau`` is at most
1e-6) and ``b = d x t``::

    s^2 = (1 - c)(2 + c) / 3,   mu = sqrt(1 - s^2)
    sigma = min(tau s^2 / (2 max(n.d, 0.05)), s),   l_c = normalize(mu d + sigma t)
    l_+- = normalize(mu d + sigma t +- CHORD s / sqrt(2) b)
    nu_+- = clamp(n.l_c +- SPREAD tau s / sqrt(2), 1e-4, 1)

lie on the chord parallel to the horizon through the ``n.l``-weighted
centroid ``l_c`` of the disc (shifted toward ``n`` by ``sigma``); the disc's
second moment along ``b`` is ``E[(l.b)^2] = s^2 / 2`` (``E[mu^2] = (1 + c +
c^2) / 3``), and along ``t`` the same, so ``n.l`` over the disc has the
spread ``tau s / sqrt(2)``.  The rule integrates the cosine exactly; ``D``
(and ``D`` times the Schlick weight) at the two chord nodes, and the
visibility, which depends only on ``n.l``, at ``n.l_c`` plus and minus its
spread, each averaged, and the averages multiplied (so a disc seen at a
grazing angle gets the mean of ``V``, convex in ``n.l``, not ``V`` of the mean
``n.l``).  ``CHORD = 0.91`` and ``SPREAD = 0.8`` (1 and 1 are the second
moments) are the values that minimise the fair protocol's alpha-0.25 ratio
(docs/benchmarks.md, "disc lights"): with ``1, 1`` it is 0.476, with the
chord on the second moment and V of the mean ``n.l`` 0.478, the 512-node
disc 0.462.  Two BRDF evaluations a light (the 12-node product rule before
it cost twelve; docs/engine.md's cost section).  For ``angle = 0`` the light
is the point form ``P D V max(n.d, 0)``, one evaluation.  Measured against
the 512-node disc (:mod:`usd_shexp.model.disc_light`) in
``tests/test_probe_lights.py``.
"""

from __future__ import annotations

import numpy as np

from usd_shexp.model.brdf import ggx_d, schlick_weight, smith_v
from usd_shexp.model.sampling import tangent_frames

#: Floats a light takes in a probe record: direction xyz, power rgb, angular diameter (degrees).
LIGHT_FLOATS = 7
#: The disc rule: two equal-weight nodes on a chord parallel to the horizon (module docstring).
NODES = 2
#: The nodes' offset along the chord and the spread of n.l for V, in units of their second moments (module docstring).
CHORD, SPREAD = 0.91, 0.8
#: Below this tangent length ``n`` is taken to be along ``+-d`` (the frame's t1 is used).
_ALIGNED = 1e-6
#: The least n.l in a disc node's visibility term (a node may sit below the horizon; its cosine is not used).
_COSINE_FLOOR = 1e-4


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


def _atan_minus(z: np.ndarray) -> np.ndarray:
    """``atan(z) - z`` without cancellation for small ``z >= 0`` (its series below 0.25)."""
    z2 = z * z
    series = z * z2 * (-1.0 / 3.0 + z2 * (1.0 / 5.0 + z2 * (-1.0 / 7.0 + z2 / 9.0)))
    return np.where(z < 0.25, series, np.arctan(z) - z)


def clipped_cosine(n_dot_d: np.ndarray, half_angle: float) -> np.ndarray:
    """``integral max(n.l, 0) dl`` over a disc of half-angle ``half_angle`` (radians) at cosine ``n_dot_d``
    to the normal, ``(N,)`` (sr): ``pi sin^2 theta n.d`` above the horizon, 0 below, and where it crosses
    it Snyder's closed form ``(n.d acos y - x u) sin^2 theta + atan(u / x)`` (``x = cot theta``, ``y = -x
    n.d / sin(n, d)``, ``u = sin(n, d) sqrt(1 - y^2)``), summed as ``sin^2 theta (n.d acos y + z) +
    (atan z - z)`` with ``z = u / x`` (``x u sin^2 theta = z cos^2 theta``), which keeps a narrow disc's
    digits in float32."""
    ct = np.clip(np.asarray(n_dot_d, dtype=np.float64), -1.0, 1.0)
    st = np.sqrt(np.maximum(1.0 - ct * ct, 0.0))
    s2 = np.sin(half_angle) ** 2
    x = np.sqrt(max(1.0 / s2 - 1.0, 0.0))  # cot theta
    y = np.clip(-x * ct / np.maximum(st, 1e-30), -1.0, 1.0)
    z = st * np.sqrt(1.0 - y * y) / max(x, 1e-30)
    partial = s2 * (ct * np.arccos(y) + z) + _atan_minus(z)
    return np.where(ct * ct > s2, np.pi * s2 * np.maximum(ct, 0.0), np.maximum(partial, 0.0))


def _disc_frame(d: np.ndarray, angle: float, n: np.ndarray):
    """``(s, centre (N, 3), t (N, 3), tau (N,))`` of a disc of unit direction ``d`` and angular diameter
    ``angle`` (degrees) seen from normals ``n (N, 3)``: its spread, the unnormalised ``mu d + sigma t``, the
    unit tangent toward ``n`` and its length (module docstring)."""
    half = np.sin(np.radians(float(angle)) / 4.0)
    one_minus_c = 2.0 * half * half  # 1 - cos(angle / 2), kept for narrow discs
    s = np.sqrt(one_minus_c * (3.0 - one_minus_c) / 3.0)  # (1 - c)(2 + c) / 3
    mu = np.sqrt(max(1.0 - s * s, 0.0))
    (t1,), _ = tangent_frames(d[None])
    nd = n @ d
    t = n - nd[:, None] * d
    tau = np.linalg.norm(t, axis=1)
    t = np.where(tau[:, None] > _ALIGNED, t / np.maximum(tau, 1e-300)[:, None], t1)
    sigma = np.minimum(tau * (0.5 * s * s) / np.maximum(nd, 0.05), s)[:, None]
    return s, mu * d + sigma * t, t, tau


def disc_directions(direction: np.ndarray, angle: float, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two unit node directions ``(N, 3)`` each of a disc light seen from surfaces of normals ``n (N, 3)``."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    d = d / np.linalg.norm(d)
    s, centre, t, _ = _disc_frame(d, angle, n)
    offset = CHORD * s / np.sqrt(2.0) * np.cross(d, t)
    return tuple(l / np.linalg.norm(l, axis=1, keepdims=True) for l in (centre + offset, centre - offset))


def disc_cosines(direction: np.ndarray, angle: float, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two ``n.l`` values ``nu_+-`` ``(N,)`` at which a disc's visibility is taken (module docstring)."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    d = d / np.linalg.norm(d)
    s, centre, _, tau = _disc_frame(d, angle, n)
    nl = np.sum(n * centre, axis=1) / np.linalg.norm(centre, axis=1)
    spread = SPREAD * tau * s / np.sqrt(2.0)
    return np.clip(nl + spread, _COSINE_FLOOR, 1.0), np.clip(nl - spread, _COSINE_FLOOR, 1.0)


def _half_terms(l: np.ndarray, n: np.ndarray, v: np.ndarray, alpha: np.ndarray):
    """``(D(n.h), (1 - l.h)^5, max(n.l, 0))`` ``(N,)`` each of unit light directions ``l (N, 3)``."""
    h = v + l
    h /= np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-300)
    return ggx_d(np.sum(n * h, axis=-1), alpha), schlick_weight(np.sum(h * l, axis=-1)), np.clip(np.sum(n * l, axis=-1), 0.0, 1.0)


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
        d = light[:3] / np.linalg.norm(light[:3])
        if light[6] > 0.0:  # a disc: the cosine in closed form, D (and Schlick's weight) and V at two nodes each
            half = np.radians(light[6]) / 2.0
            omega = 4.0 * np.pi * np.sin(half / 2.0) ** 2
            scale = clipped_cosine(n @ d, half) / (omega * NODES * NODES)
            terms = [_half_terms(l, n, v, alpha) for l in disc_directions(d, light[6], n)]
            vis = sum(smith_v(nv, nu, alpha) for nu in disc_cosines(d, light[6], n)) * scale
            w0 = sum(dd for dd, _, _ in terms) * vis
            w1 = sum(dd * f for dd, f, _ in terms) * vis
        else:  # a point light: one node, d, with its cosine
            dd, f, nl = _half_terms(np.broadcast_to(d, n.shape), n, v, alpha)
            w0 = dd * smith_v(nv, nl, alpha) * nl
            w1 = w0 * f
        e0 += w0[:, None] * light[3:6]
        e1 += w1[:, None] * light[3:6]
    return e0, e1
