"""Cube-map geometry in the OpenEXR ``envmap=cube`` convention.

Layout: six square faces of size F stacked vertically in the order
+X, -X, +Y, -Y, +Z, -Z (an image of F x 6F pixels).  The in-face orientation
is that of OpenEXR's ``ImfEnvmap.cpp`` (``CubeMap::direction`` composed with
``CubeMap::pixelPosition``).  Writing ``s = 2 (x + 0.5) / F - 1`` for the
column and ``t = 2 (y + 0.5) / F - 1`` for the row inside a face (both run
-1 -> 1, left to right and top to bottom), the unnormalised directions are::

    +X: ( 1, -t,  s)      -X: (-1, -t, -s)
    +Y: ( s,  1, -t)      -Y: ( s, -1,  t)
    +Z: (-s, -t,  1)      -Z: ( s, -t, -1)

Texel *centres* sit at ``(i + 0.5) / F`` as in OpenImageIO and GPU samplers;
OpenEXR's own ``direction`` puts the first and last pixel centre on the cube
edge instead, a difference of half a texel scaled by ``1/F`` that matters
only when comparing pixel-exact resamplings.

Solid angles use the closed form of the area of a face rectangle projected
onto the unit sphere: for corners (s0, t0), (s1, t1) on the face plane at
distance 1, ``omega = f(s1,t1) - f(s0,t1) - f(s1,t0) + f(s0,t0)`` with
``f(s, t) = atan2(s t, sqrt(s^2 + t^2 + 1))``.
"""

from __future__ import annotations

import numpy as np

FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def face_directions(face: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unnormalised directions for face coordinates ``s, t`` in [-1, 1].

    ``s`` and ``t`` broadcast together; returns ``[..., 3]``.
    """
    s, t = np.broadcast_arrays(np.asarray(s, dtype=np.float64), np.asarray(t, dtype=np.float64))
    one = np.ones_like(s)
    if face == 0:
        comps = (one, -t, s)
    elif face == 1:
        comps = (-one, -t, -s)
    elif face == 2:
        comps = (s, one, -t)
    elif face == 3:
        comps = (s, -one, t)
    elif face == 4:
        comps = (-s, -t, one)
    elif face == 5:
        comps = (s, -t, -one)
    else:
        raise ValueError(f"cube face index must be 0..5, got {face}")
    return np.stack(comps, axis=-1)


# Per face: which component and sign give s and t (the inverse of the table above).
_S_COMP = np.array([2, 2, 0, 0, 0, 0])
_S_SIGN = np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0])
_T_COMP = np.array([1, 1, 2, 2, 1, 1])
_T_SIGN = np.array([-1.0, -1.0, -1.0, 1.0, -1.0, -1.0])


def direction_to_face(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face index and face coordinates (s, t) in [-1, 1] for directions ``(N, 3)``.

    The inverse of :func:`face_directions`; ties between axes go to X, then Y,
    as in OpenEXR's ``faceAndPixelPosition``.  Accepts ``[..., 3]``.
    """
    d = np.asarray(d)
    shape = d.shape[:-1]
    d = d.reshape(-1, 3)
    ad = np.abs(d)
    axis = np.argmax(ad, axis=1)
    rows = np.arange(d.shape[0])
    major = ad[rows, axis]
    face = 2 * axis + (d[rows, axis] <= 0)
    inv = 1.0 / np.where(major > 0, major, 1.0)
    s = d[rows, _S_COMP[face]] * (_S_SIGN[face] * inv)
    t = d[rows, _T_COMP[face]] * (_T_SIGN[face] * inv)
    return face.reshape(shape), np.clip(s, -1.0, 1.0).reshape(shape), np.clip(t, -1.0, 1.0).reshape(shape)


def texel_directions(size: int) -> np.ndarray:
    """Unit directions of all texel centres, shape ``(6, size, size, 3)``."""
    c = (np.arange(size) + 0.5) * (2.0 / size) - 1.0
    s, t = np.meshgrid(c, c, indexing="xy")  # s varies along columns, t along rows
    dirs = np.stack([face_directions(f, s, t) for f in range(6)])
    return dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)


def _corner_area(s: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.arctan2(s * t, np.sqrt(s * s + t * t + 1.0))


def texel_solid_angles(size: int) -> np.ndarray:
    """Exact solid angle (steradians) of every texel, shape ``(6, size, size)``.

    Identical for the six faces; they sum to 4 pi up to float64 rounding.
    """
    e = np.arange(size + 1) * (2.0 / size) - 1.0
    a = _corner_area(e[None, :], e[:, None])  # (size+1, size+1), [row(t), col(s)]
    face = a[1:, 1:] - a[:-1, 1:] - a[1:, :-1] + a[:-1, :-1]
    return np.broadcast_to(face, (6, size, size)).copy()


def to_image(faces: np.ndarray) -> np.ndarray:
    """``(6, F, F, C)`` faces -> ``(6F, F, C)`` vertically stacked image."""
    f = faces.shape[1]
    return faces.reshape(6 * f, f, *faces.shape[3:])


def from_image(image: np.ndarray) -> np.ndarray:
    """``(6F, F, C)`` vertically stacked image -> ``(6, F, F, C)`` faces."""
    h, w = image.shape[:2]
    if h != 6 * w:
        raise ValueError(f"a cube map is F wide and 6F tall; got {w} x {h}")
    return image.reshape(6, w, w, *image.shape[2:])
