"""Lat-long (equirectangular) geometry in the OpenEXR / UsdLux DomeLight convention.

An image of W x H pixels (W = 2H).  Pixel row 0 is latitude +pi/2 (+Y),
column 0 is longitude +pi, and::

    direction = (sin(lon) cos(lat), sin(lat), cos(lon) cos(lat))

so latitude 0 / longitude 0 is +Z and longitude +pi/2 is +X.  Texel centres:
``lat_j = pi/2 - (j + 0.5) pi / H``, ``lon_i = pi - (i + 0.5) 2 pi / W``.

The exact solid angle of row j is
``(2 pi / W) (sin(lat_top) - sin(lat_bottom)) = (2 pi / W) 2 sin(pi / 2H) cos(lat_j)``,
which is method.md's ``(pi/H)(2pi/W) cos(lat)`` times ``sinc``-like factor
``sin(pi/2H) / (pi/2H)``; the rows sum to 4 pi exactly.
"""

from __future__ import annotations

import numpy as np


def texel_directions(height: int, width: int) -> np.ndarray:
    """Unit directions of texel centres, ``(H, W, 3)``."""
    lat = np.pi / 2 - (np.arange(height) + 0.5) * np.pi / height
    lon = np.pi - (np.arange(width) + 0.5) * 2 * np.pi / width
    cl = np.cos(lat)[:, None]
    return np.stack(
        np.broadcast_arrays(np.sin(lon)[None, :] * cl, np.sin(lat)[:, None], np.cos(lon)[None, :] * cl), axis=-1
    )


def texel_solid_angles(height: int, width: int) -> np.ndarray:
    """Exact solid angle (sr) of every texel, ``(H, W)``."""
    edges = np.pi / 2 - np.arange(height + 1) * np.pi / height
    rows = (2 * np.pi / width) * (np.sin(edges[:-1]) - np.sin(edges[1:]))
    return np.broadcast_to(rows[:, None], (height, width)).copy()


def direction_to_pixel(d: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates ``(x, y)`` of directions ``[..., 3]``.

    Pixel centres sit at integer + 0.5; x in [0, W) wraps, y in [0, H].
    """
    d = np.asarray(d, dtype=np.float64)
    lon = np.arctan2(d[..., 0], d[..., 2])
    lat = np.arcsin(np.clip(d[..., 1] / np.maximum(np.linalg.norm(d, axis=-1), 1e-300), -1.0, 1.0))
    x = (np.pi - lon) / (2 * np.pi) * width
    y = (np.pi / 2 - lat) / np.pi * height
    return np.mod(x, width), y


def stretch_latlong(img: np.ndarray) -> np.ndarray:
    """An ``(H, W, C)`` image of any aspect as an ``(H', 2H', C)`` lat-long, mapped by ``(u, v)``.

    A renderer reads a lat-long texture at ``u = longitude / 2 pi``, ``v =
    latitude / pi`` whatever its size, so a texel ``(x, y)`` covers the same
    ``(u, v)`` cell after the resampling.  ``H' = max(H, ceil(W / 2))`` (no
    axis loses resolution); bilinear in ``(u, v)`` at texel centres,
    wrapping in ``u`` and clamped in ``v``.
    """
    h, w = img.shape[:2]
    h2 = max(h, (w + 1) // 2)
    x = (np.arange(2 * h2) + 0.5) / (2 * h2) * w - 0.5
    y = np.clip((np.arange(h2) + 0.5) / h2 * h - 0.5, 0.0, h - 1.0)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[None, :, None], (y - y0)[:, None, None]
    xa, xb = np.mod(x0, w), np.mod(x0 + 1, w)
    ya, yb = y0, np.minimum(y0 + 1, h - 1)
    top = img[ya][:, xa] * (1 - fx) + img[ya][:, xb] * fx
    bottom = img[yb][:, xa] * (1 - fx) + img[yb][:, xb] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)
