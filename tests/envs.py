"""Small synthetic environments shared by the core tests (no HDRI needed)."""

from pathlib import Path

import numpy as np
import pytest

from usd_shexp import Environment
from usd_shexp.envmap import cubemap

#: The project's real HDRIs (CC0, shipped in the repository: samples/hdri/README.md).
HDRI = Path(__file__).resolve().parents[1] / "samples" / "hdri"


def sun_and_sky(face: int = 32) -> Environment:
    """A blue-to-white sky gradient, a darker ground and a bright vMF "sun"."""
    d = cubemap.texel_directions(face)
    y = d[..., 1:2]
    sky = np.where(y > 0, 0.3 + 0.7 * np.array([0.5, 0.7, 1.0]) * y, 0.1 * np.array([0.6, 0.5, 0.4]))
    sun_dir = np.array([0.4, 0.6, -0.69])
    sun_dir /= np.linalg.norm(sun_dir)
    sun = 30.0 * np.exp(40.0 * (d @ sun_dir - 1.0))[..., None] * np.array([1.0, 0.9, 0.7])
    return Environment.from_cube(sky + sun)


def hdri(name: str) -> Environment:
    path = HDRI / f"{name}.exr"
    assert path.is_file(), f"{path} is missing: the HDRIs ship with the repository (samples/hdri)"
    with pytest.warns(UserWarning) if name == "courtyard" else _nothing():
        return Environment.load(path)


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
