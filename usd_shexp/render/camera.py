"""The frame's camera: view and projection matrices, and the framing default (pxr-free).

Matrices are ``(4, 4)`` float64 in column convention (``p' = M @ [p, 1]``).
``view`` maps the stage frame (world space, stage units) to the eye frame
(the camera at the origin looking down -Z, +Y up, as UsdGeomCamera and
OpenGL have it); ``projection`` maps the eye frame to OpenGL clip space
(``z`` in ``[-w, w]`` between the near and far planes).
:mod:`usd_shexp.usd.render_stage` builds them from a UsdGeomCamera's
``Gf.Camera`` (its frustum conformed to the frame's aspect); a stage
without a camera gets :func:`framing_camera`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The framing default's vertical field of view (degrees) and its view direction (toward the camera,
#: in (right, up, toward-viewer) terms of the stage's up axis: azimuth 45 degrees, elevation about 30).
FRAMING_FOV = 40.0
FRAMING_DIRECTION = (1.0, 0.8, 1.0)


@dataclass
class Camera:
    """One camera: ``view`` and ``projection`` ``(4, 4)``, ``position`` ``(3,)`` (stage frame), frame ``size`` (W, H);
    ``name``: the camera prim path, or ``"<framing default>"``."""

    view: np.ndarray
    projection: np.ndarray
    size: tuple[int, int]
    name: str

    @property
    def position(self) -> np.ndarray:
        """The eye in the stage frame: ``-R^T t`` of the view matrix ``[R t]``."""
        return -self.view[:3, :3].T @ self.view[:3, 3]

    @property
    def view_projection(self) -> np.ndarray:
        return self.projection @ self.view


def look_at(eye, target, up) -> np.ndarray:
    """The view matrix of a camera at ``eye`` looking at ``target`` with ``up`` roughly up."""
    eye, target, up = (np.asarray(x, np.float64) for x in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[:3, :3] = np.stack([right, true_up, back])
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL's perspective projection (``gluPerspective``)."""
    f = 1.0 / np.tan(np.radians(fov_y_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    m[2, 2], m[2, 3] = (far + near) / (near - far), 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def framing_camera(lo, hi, size: tuple[int, int], up_axis: str = "Y") -> Camera:
    """A camera that sees the whole box ``[lo, hi]`` (stage frame): it looks at the box's centre from
    :data:`FRAMING_DIRECTION` (azimuth 45 degrees, above the ground plane of ``up_axis``) with a vertical field of
    view of :data:`FRAMING_FOV`, far enough that the box's bounding sphere fits the narrower of the two fields."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre, radius = 0.5 * (lo + hi), max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
    a, b, c = FRAMING_DIRECTION
    direction = np.array([a, b, c]) if up_axis == "Y" else np.array([a, -c, b])
    direction /= np.linalg.norm(direction)
    up = np.array([0.0, 1.0, 0.0]) if up_axis == "Y" else np.array([0.0, 0.0, 1.0])
    aspect = size[0] / size[1]
    half = np.radians(FRAMING_FOV) / 2.0
    narrow = min(half, np.arctan(np.tan(half) * aspect))
    distance = radius / np.sin(narrow)
    view = look_at(centre + distance * direction, centre, up)
    near, far = max(distance - radius, 0.0) * 0.5 + 1e-3 * radius, distance + radius * 1.01
    return Camera(view, perspective(FRAMING_FOV, aspect, near, far), (int(size[0]), int(size[1])), "<framing default>")


__all__ = ["Camera", "look_at", "perspective", "framing_camera", "FRAMING_FOV"]
