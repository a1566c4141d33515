"""The QA protocol of method.md: sphere renders compared with exact quadrature.

A unit sphere seen by an orthographic camera from 14 directions (the 6 axes
and the 8 cube diagonals), ``resolution x resolution`` pixels each; every
pixel whose normal faces the camera is a sample with ``n`` the sphere normal
and ``v`` the direction toward the camera.  Per case (environment, alpha,
material) the MSE of linear RGB radiance over all samples is computed for
SHE and for split-sum against the reference: exact quadrature of E over the
capture at no less than 256 x 128 lat-long texels, area-averaged.

Aggregation per alpha: the geometric mean over that alpha's cases of the
per-case ratio MSE_SHE / MSE_split-sum; and the share of all cases in which
SHE has the lower MSE.

With light separation (:mod:`usd_shexp.fitting.light_separation`) the methods are
fitted or prefiltered on the capture's *residual* and the renderer draws the
separated lights: :func:`compare` with ``lighting`` adds to each named
method the light terms it gets (exact quadrature of a disc,
:func:`usd_shexp.model.disc_light.light_terms`; a probe's own disc lights,
:func:`point_light_terms`), and the reference stays that of the FULL
capture.  The fair comparison gives split-sum every light SHE has (the
bake's separated light and the probe's disc lights, the split-sum
prefiltered from the same residual the fit saw); the end-to-end one compares
with a plain split-sum chain of the full capture.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from usd_shexp.envmap.environment import Environment
from usd_shexp.fitting.light_separation import extract_lights
from usd_shexp.model.probe_lights import as_rows, light_terms as probe_light_terms
from usd_shexp.baselines.reference import reflectance_terms_multi
from usd_shexp.baselines.splitsum import SplitSum

QA_ALPHAS = (0.25, 0.36, 0.49, 0.64, 0.81, 1.0)
MATERIALS = {"dielectric": (0.04, 0.04, 0.04), "gold": (1.0, 0.766, 0.336)}
REFERENCE_HEIGHT = 128


@dataclass(frozen=True)
class SphereViews:
    """Samples of the sphere renders.

    ``n, v``: ``(N, 3)``; ``view``: ``(N,)`` view index 0..13; ``pixel``:
    ``(N, 2)`` (row, col) in a ``resolution x resolution`` image;
    ``cameras``: ``(14, 3)`` unit directions toward the cameras.
    """

    n: np.ndarray
    v: np.ndarray
    view: np.ndarray
    pixel: np.ndarray
    cameras: np.ndarray
    resolution: int

    def image(self, values: np.ndarray, view: int, background=0.0) -> np.ndarray:
        """Scatter per-sample ``values (N, C)`` of one view into an image ``(R, R, C)``."""
        values = np.asarray(values)
        out = np.full((self.resolution, self.resolution) + values.shape[1:], background, dtype=np.float64)
        sel = self.view == view
        out[self.pixel[sel, 0], self.pixel[sel, 1]] = values[sel]
        return out


def camera_directions() -> np.ndarray:
    """The 6 axes and 8 cube diagonals, ``(14, 3)`` unit vectors."""
    axes = np.concatenate([np.eye(3), -np.eye(3)])[[0, 3, 1, 4, 2, 5]]
    diag = np.array([[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)], dtype=np.float64) / np.sqrt(3)
    return np.concatenate([axes, diag])


@lru_cache(maxsize=8)
def sphere_views(resolution: int = 32) -> SphereViews:
    """Sample normals and view vectors of the 14 orthographic sphere renders.

    Each camera looks along ``-c``; image "up" is world +Y projected (world
    +Z for the two Y-axis views); pixel centres at ``(i + 0.5) / R``.
    """
    cams = camera_directions()
    coords = (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0
    ns, vs, views, pixels = [], [], [], []
    for k, c in enumerate(cams):
        up = np.array([0.0, 1.0, 0.0]) if abs(c[1]) < 0.99 else np.array([0.0, 0.0, -np.sign(c[1])])
        right = np.cross(up, c)
        right /= np.linalg.norm(right)
        up = np.cross(c, right)
        row, col = np.meshgrid(np.arange(resolution), np.arange(resolution), indexing="ij")
        x, y = coords[col], -coords[row]
        rr = x * x + y * y
        inside = rr < 1.0
        z = np.sqrt(1.0 - rr[inside])
        n = x[inside, None] * right + y[inside, None] * up + z[:, None] * c
        ns.append(n)
        vs.append(np.broadcast_to(c, n.shape))
        views.append(np.full(n.shape[0], k))
        pixels.append(np.stack([row[inside], col[inside]], axis=-1))
    return SphereViews(
        np.concatenate(ns), np.concatenate(vs).copy(), np.concatenate(views), np.concatenate(pixels), cams, resolution
    )


def reference_environment(env: Environment, height: int = REFERENCE_HEIGHT) -> Environment:
    """The capture as a lat-long of at least 256 x 128, area-averaged."""
    return env.to_latlong(max(height, REFERENCE_HEIGHT))


@dataclass
class QAResult:
    """MSE per case: ``mse[method][material]`` is ``(len(alphas),)``."""

    alphas: tuple[float, ...]
    mse: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def ratio(self, material: str, method: str = "she", baseline: str = "splitsum") -> np.ndarray:
        return self.mse[method][material] / np.maximum(self.mse[baseline][material], 1e-300)

    def to_dict(self) -> dict:
        return {
            "alphas": list(self.alphas),
            "mse": {m: {k: v.tolist() for k, v in d.items()} for m, d in self.mse.items()},
        }


def reference_terms(env: Environment, views: SphereViews, alphas=QA_ALPHAS):
    """Exact ``(E0, E1)`` per alpha over the sphere samples: lists of ``(N, 3)``."""
    ref = reference_environment(env)
    return reflectance_terms_multi(ref, views.n, views.v, alphas)


def point_light_terms(lights, views: SphereViews, alphas=QA_ALPHAS):
    """``[(E0, E1), ...]`` per alpha on ``views``' samples of probe lights ``(k, 7)`` (a probe's ``lights``,
    :mod:`usd_shexp.model.probe_lights`); None when there are none."""
    lights = as_rows(lights)
    if not len(lights):
        return None
    count = views.n.shape[0]
    return [probe_light_terms(lights, views.n, views.v, np.full(count, float(a))) for a in alphas]


def add_terms(*lightings):
    """The sum of per-alpha ``[(E0, E1), ...]`` light terms (None entries skipped; None if all are)."""
    given = [l for l in lightings if l is not None]
    if not given:
        return None
    return [(sum(t[k][0] for t in given), sum(t[k][1] for t in given)) for k in range(len(given[0]))]


def residual_splitsum(env: Environment, count: int, threshold: float, radius: float, face: int, samples: int,
                      alphas=QA_ALPHAS, min_share: float = 0.0):
    """The split-sum baseline of the fair comparison: ``(chain, lights (k, 7))``.

    ``env``'s peaks split off as a fit with probe lights does
    (:func:`usd_shexp.fitting.light_separation.extract_lights` with ``count``,
    ``threshold``, ``radius``, ``min_share``), the residual prefiltered into a chain of face
    ``face`` with ``samples`` GGX samples per texel (only the levels
    ``alphas`` read, :meth:`usd_shexp.baselines.splitsum.SplitSum.from_environment`);
    the renderer draws the lights for it (:func:`point_light_terms`).
    """
    residual, lights = extract_lights(env, count, threshold, radius, min_share)
    return SplitSum.from_environment(residual, face, samples, alphas), lights


def compare(env: Environment, methods: dict, alphas=QA_ALPHAS, materials=MATERIALS, views=None, terms=None,
            lighting: dict | None = None) -> QAResult:
    """Run the protocol for ``methods`` (name -> object with ``evaluate(n, v, alpha, f0)``).

    ``terms``: precomputed :func:`reference_terms` of ``env`` to share between
    calls.  ``lighting``: ``{method name: [(E0, E1), ...]}``, per alpha on
    ``views``' samples, the separated lights the renderer draws for that
    method (:func:`usd_shexp.model.disc_light.light_terms`, :func:`point_light_terms`,
    summed with :func:`add_terms`), added to its estimate; such methods were
    fitted or prefiltered on the residual, while ``env`` (the reference) is
    the FULL capture.
    """
    views = views or sphere_views()
    terms = terms or reference_terms(env, views, alphas)
    lighting = lighting or {}
    result = QAResult(tuple(alphas), {name: {} for name in methods})
    for name, method in methods.items():
        lit = lighting.get(name)
        for mat, f0 in materials.items():
            f0 = np.asarray(f0, dtype=np.float64)
            errs = []
            for k, (a, (e0, e1)) in enumerate(zip(alphas, terms)):
                truth = f0 * e0 + (1.0 - f0) * e1
                est = method.evaluate(views.n, views.v, a, f0=f0)
                if lit is not None:
                    est = est + f0 * lit[k][0] + (1.0 - f0) * lit[k][1]
                errs.append(np.mean((est - truth) ** 2))
            result.mse[name][mat] = np.array(errs)
    return result


def aggregate(results: list[QAResult], method: str = "she", baseline: str = "splitsum") -> dict:
    """Per-alpha geometric-mean MSE ratio and the share of cases won."""
    alphas = results[0].alphas
    logs = [[] for _ in alphas]
    wins, total = 0, 0
    for res in results:
        for mat in res.mse[method]:
            ratio = res.ratio(mat, method, baseline)
            for i, r in enumerate(ratio):
                logs[i].append(np.log(max(r, 1e-300)))
            wins += int(np.sum(ratio < 1.0))
            total += ratio.size
    return {
        "alphas": list(alphas),
        "ratio": [float(np.exp(np.mean(l))) for l in logs],
        "win_share": wins / max(total, 1),
        "cases": total,
    }
