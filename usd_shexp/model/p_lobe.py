"""P's lobe: where and how sharply P is evaluated, as functions of the view.

A GGX lobe seen at a grazing angle is neither centred on the mirror
direction nor as wide as at normal incidence; a function of the mirror
direction ``r`` alone (the talk's P) must serve both.  P (and its alpha
terms, :mod:`usd_shexp.model.probe`) is therefore evaluated at a direction ``d``
and with a roughness ``alpha_p`` that depend on ``n.v``::

    s       = kappa sqrt(alpha) (1 - n.v)^e        lean toward the normal
    d       = normalize((1 - s) r + s n)
    alpha_p = alpha (1 - beta (1 - n.v)^f)         P's band attenuation g_l(alpha_p; c_p)

``p_lobe = (kappa, e, beta, f)``; :data:`NO_LOBE` ``(0, 1, 0, 1)`` (the
fallback, and the talk's model) is ``d = r``, ``alpha_p = alpha``.  ``kappa``
and ``beta`` lie in [0, 1] (``beta < 1``), so ``s`` lies in [0, 1], ``d`` is
never degenerate (``n.r = n.v >= 0``) and ``alpha_p > 0``; ``e, f`` in
[0, 16].  The lean follows the GGX lobe's off-specular mass (Lagarde and de
Rousiers' "dominant direction", *Moving Frostbite to PBR*, 2014; the lobe's
exact mean direction leans about twice as far as the fit likes, see
docs/method.md); the sharpening follows the lobe's compression toward the
horizon at grazing views.  The alpha terms' ``phi`` stays a function of
``alpha``.  The four constants are float16 numbers (a probe rounds them), so
the engine buffer's header holds them exactly (docs/engine.md).
"""

from __future__ import annotations

import numpy as np

#: ``p_lobe`` of the model without view-dependent lobe terms: ``d = r``, ``alpha_p = alpha``.
NO_LOBE = (0.0, 1.0, 0.0, 1.0)


def rounded(p_lobe) -> tuple[float, float, float, float]:
    """``p_lobe`` as float16 numbers (what a probe and the engine header hold)."""
    return tuple(float(np.float16(c)) for c in p_lobe)


def lobe_problem(p_lobe) -> str | None:
    """What is wrong with ``p_lobe`` (None when nothing)."""
    values = tuple(p_lobe)
    if len(values) != 4:
        return f"must be four numbers (kappa, e, beta, f), got {values}"
    kappa, e, beta, f = (float(c) for c in values)
    if not (0.0 <= kappa <= 1.0 and 0.0 <= beta < 1.0 and 0.0 <= e <= 16.0 and 0.0 <= f <= 16.0):
        return f"must be (kappa in [0, 1], e in [0, 16], beta in [0, 1), f in [0, 16]), got {values}"
    return None


def lobe_frame(r: np.ndarray, h: np.ndarray, alpha: np.ndarray, p_lobe) -> tuple[np.ndarray, np.ndarray]:
    """``(d [..., 3], alpha_p [...])`` for unit ``r``, ``h_r`` ``[..., 3]`` and ``alpha`` ``[...]``.

    The normal is recovered from ``r`` and ``h_r`` (``n = 2 (h_r.r) h_r - r``,
    since ``h_r`` bisects ``n`` and ``r``) and ``n.v = n.r``.
    """
    kappa, e, beta, f = (float(c) for c in p_lobe)
    alpha = np.asarray(alpha, dtype=np.float64)
    if kappa == 0.0 and beta == 0.0:
        return r, alpha
    n = 2.0 * np.sum(h * r, axis=-1, keepdims=True) * h - r
    grazing = 1.0 - np.clip(np.sum(n * r, axis=-1), 0.0, 1.0)  # 1 - n.v
    d = r
    if kappa:
        s = (kappa * np.sqrt(alpha) * grazing**e)[..., None]
        d = (1.0 - s) * r + s * n
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return d, alpha * (1.0 - beta * grazing**f) if beta else alpha


__all__ = ["NO_LOBE", "rounded", "lobe_problem", "lobe_frame"]
