"""Default influence radii of authored probes (docs/engine.md, "Influence").

An authored probe's influence sphere is ``shexp:influenceRadius`` when the
author set one.  Otherwise, in stage units:

* the distance to the nearest other authored probe (so neighbouring spheres
  reach each other's centres and every point between them has weight);
* a lone probe (or one whose every neighbour coincides with it): the
  distance to the farthest corner of the stage's world bounds, so it covers
  the whole stage;
* a lone probe in a stage with no extent: ``LONE_FALLBACK_METERS`` (10 m)
  converted to stage units.

The shader's weight is ``(1 - (d/R)^2)^2`` inside the sphere, 0 outside.
"""

from __future__ import annotations

import numpy as np

LONE_FALLBACK_METERS = 10.0
AUTHORED, NEAREST, STAGE_BOUNDS, FALLBACK = "authored", "nearestProbe", "stageBounds", "fallback"


def default_radii(positions, bounds=None, meters_per_unit: float = 1.0) -> tuple[np.ndarray, list[str]]:
    """``(radii (K,), sources)`` by the rules above for authored probes at ``positions`` ``(K, 3)``.

    ``bounds``: the stage's world-space ``(lo, hi)`` ``(3,)`` each, or None when empty.
    ``sources`` names the rule used per probe (``nearestProbe``, ``stageBounds``, ``fallback``).
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    dist[dist <= 0.0] = np.inf  # itself, and probes on the same spot
    radii = dist.min(axis=1) if len(pos) else np.zeros(0)
    sources = [NEAREST] * len(pos)
    for k in np.flatnonzero(~np.isfinite(radii)):
        if bounds is not None:
            lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
            corners = np.array([[(lo, hi)[(c >> a) & 1][a] for a in range(3)] for c in range(8)])
            far = float(np.linalg.norm(corners - pos[k], axis=1).max())
            if far > 0.0:
                radii[k], sources[k] = far, STAGE_BOUNDS
                continue
        radii[k], sources[k] = LONE_FALLBACK_METERS / meters_per_unit, FALLBACK
    return radii, sources


__all__ = ["default_radii", "LONE_FALLBACK_METERS", "AUTHORED", "NEAREST", "STAGE_BOUNDS", "FALLBACK"]
