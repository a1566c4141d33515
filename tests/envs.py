"""Small synthetic environments shared by the core tests (no HDRI needed)."""

from pathlib import Path

import numpy as np
import pytest

from usd_shexp import Environment
from usd_shexp.envmap import cubemap, latlong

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


#: The small sun of :func:`sky_and_small_sun`: direction (not on a texel grid), angular diameter (degrees),
#: power (RGB, radiance x sr).
SMALL_SUN = (np.array([0.41, 0.57, -0.711]) / np.linalg.norm([0.41, 0.57, -0.711]), 0.5, np.array([2.0, 1.8, 1.4]))


def _sky(d: np.ndarray) -> np.ndarray:
    """A dim sky (brighter toward the zenith) over a darker ground, ``(..., 3)``: below 1.5 x any mean with the sun."""
    y = d[..., 1:2]
    return np.where(y > 0, 0.45 + 0.3 * np.array([0.8, 0.9, 1.0]) * y, 0.25 * np.array([0.6, 0.5, 0.4]))


def sky_and_small_sun(layout: str, size: int, sun=SMALL_SUN) -> Environment:
    """:func:`_sky` plus a uniform disc sun ``sun = (direction, diameter degrees, power RGB)``, as a lat-long of
    height ``size`` or a cube of face ``size``: each texel the sky at its centre plus the sun's radiance times
    the share of the texel's solid angle inside the disc (``k x k`` sub-texels, weighted by their solid angle,
    in the texels near the sun, ``k`` enough for 32 sub-texels across the disc), the shares scaled so that
    the sun's power is ``power`` exactly."""
    direction, diameter, power = sun
    cos_r = np.cos(np.radians(diameter) / 2.0)
    radiance = np.asarray(power) / (2.0 * np.pi * (1.0 - cos_r))
    if layout == "latlong":
        h, w = size, 2 * size
        dirs = latlong.texel_directions(h, w)
        j, i = np.divmod(np.arange(h * w), w)
        step = np.pi / h
    else:
        dirs = cubemap.texel_directions(size)
        f, rest = np.divmod(np.arange(6 * size * size), size * size)
        j, i = np.divmod(rest, size)
        step = 2.0 / size
    data = _sky(dirs).reshape(-1, 3)
    near = np.flatnonzero(dirs.reshape(-1, 3) @ direction > np.cos(np.radians(diameter) / 2.0 + step))
    k = int(np.ceil(32 * np.degrees(step) / diameter))
    offsets = (np.arange(k) + 0.5) / k
    a, b = np.meshgrid(offsets, offsets, indexing="ij")
    if layout == "latlong":
        lat = np.pi / 2 - (j[near, None] + a.reshape(1, -1)) * step
        lon = np.pi - (i[near, None] + b.reshape(1, -1)) * 2.0 * np.pi / w
        sub = np.stack([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)], axis=-1)
        weight = np.cos(lat)
    else:
        s = (i[near, None] + b.reshape(1, -1)) * step - 1.0
        t = (j[near, None] + a.reshape(1, -1)) * step - 1.0
        sub = np.empty(s.shape + (3,))
        for face in range(6):
            sel = f[near] == face
            sub[sel] = cubemap.face_directions(face, s[sel], t[sel])
        weight = (1.0 + s * s + t * t) ** -1.5
        sub /= np.linalg.norm(sub, axis=-1, keepdims=True)
    share = ((sub @ direction >= cos_r) * weight).sum(axis=1) / weight.sum(axis=1)
    omega = (latlong.texel_solid_angles(h, w) if layout == "latlong" else cubemap.texel_solid_angles(size)).reshape(-1)
    share *= 2.0 * np.pi * (1.0 - cos_r) / (share @ omega[near])
    data[near] += share[:, None] * radiance
    if layout == "latlong":
        return Environment.from_latlong(data.reshape(h, w, 3), source="sky_and_small_sun")
    return Environment.from_cube(data.reshape(6, size, size, 3), source="sky_and_small_sun")
