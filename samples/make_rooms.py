"""Generate the closed-room samples ``samples/rooms/`` (the generated files are committed).

Two 6 x 3 x 6 m rooms (Y up, metres), each a floor, a ceiling and four walls
made of *single-sided planes* (one quad Mesh each), the layout of shader-ball
and product scenes, lit by a RectLight under the ceiling, with a solid 1 m
box standing on the floor:

* ``room_single.usda``: every plane faces into the room (right-handed winding);
* ``room_double.usda``: the same planes wound to face *out* of the room but
  ``doubleSided = true``, so they are front-facing from both sides.

Each has five authored probes (three in the open air, ``InBox`` inside the
solid box, ``InWall`` 2 cm behind a wall) and a 5 x 5 x 5 probe volume that
fills the room.  Ray-crossing parity would call every point of these rooms
"inside"; the back-face rule (:mod:`usd_shexp.capture.placement`) keeps the open air.

    python samples/make_rooms.py [OUT_DIR]
"""

from __future__ import annotations

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))  # run from a checkout without installing

from usd_shexp.plugins import register_plugins  # noqa: E402

register_plugins()

import numpy as np  # noqa: E402
from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade, Vt  # noqa: E402

sys.path.insert(0, HERE)
from make_courtyard import preview_material  # noqa: E402

#: room interior: x, z in [-HALF, HALF], y in [0, HEIGHT]
HALF, HEIGHT = 3.0, 3.0
#: the solid box: centre and half size (it stands on the floor)
BOX_CENTRE, BOX_HALF = (1.5, 0.5, 1.5), 0.5
#: authored probes: name -> position; the first three are in the open air
PROBES = {
    "Centre": (0.0, 1.5, 0.0),
    "NearWall": (2.9, 1.2, -1.0),
    "Corner": (-2.75, 0.25, -2.75),
    "InBox": (1.5, 0.5, 1.5),
    "InWall": (3.02, 1.5, 1.0),
}
OPEN_AIR = ("Centre", "NearWall", "Corner")
#: the volume: centre, size, spacing (5 x 5 x 5 points), clearance
VOLUME = ((0.0, 1.5, 0.0), (5.0, 2.5, 5.0), (1.25, 0.625, 1.25), 0.1)


def _plane(stage, path: str, corners, facing, double_sided: bool, material) -> None:
    """One quad Mesh through ``corners`` (4, 3), wound so its right-handed normal is ``facing``."""
    pts = np.asarray(corners, float)
    if np.dot(np.cross(pts[1] - pts[0], pts[2] - pts[0]), facing) < 0:
        pts = pts[::-1]
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in pts]))
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, pts.min(0))), Gf.Vec3f(*map(float, pts.max(0)))]))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(double_sided)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)


def make_room(path: str, double_sided: bool) -> str:
    """Write one room (module doc) to ``path``; returns it."""
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    for scope in ("Materials", "Room", "Probes"):
        UsdGeom.Scope.Define(stage, f"/World/{scope}")
    wall = preview_material(stage, "/World/Materials/Wall", (0.7, 0.68, 0.62))
    floor = preview_material(stage, "/World/Materials/Floor", (0.45, 0.35, 0.25))
    h, y = HALF, HEIGHT
    planes = {  # name: (corners, normal facing into the room)
        "Floor": ([(-h, 0, -h), (h, 0, -h), (h, 0, h), (-h, 0, h)], (0, 1, 0)),
        "Ceiling": ([(-h, y, -h), (h, y, -h), (h, y, h), (-h, y, h)], (0, -1, 0)),
        "WallNegX": ([(-h, 0, -h), (-h, y, -h), (-h, y, h), (-h, 0, h)], (1, 0, 0)),
        "WallPosX": ([(h, 0, -h), (h, y, -h), (h, y, h), (h, 0, h)], (-1, 0, 0)),
        "WallNegZ": ([(-h, 0, -h), (h, 0, -h), (h, y, -h), (-h, y, -h)], (0, 0, 1)),
        "WallPosZ": ([(-h, 0, h), (h, 0, h), (h, y, h), (-h, y, h)], (0, 0, -1)),
    }
    for name, (corners, inward) in planes.items():
        facing = np.asarray(inward, float) * (-1.0 if double_sided else 1.0)
        _plane(stage, f"/World/Room/{name}", corners, facing, double_sided, floor if name == "Floor" else wall)
    box = UsdGeom.Cube.Define(stage, "/World/Room/Box")
    box.CreateSizeAttr(2.0 * BOX_HALF)
    box.AddTranslateOp().Set(Gf.Vec3d(*BOX_CENTRE))
    UsdShade.MaterialBindingAPI.Apply(box.GetPrim()).Bind(wall)
    light = UsdLux.RectLight.Define(stage, "/World/Room/CeilingLight")
    light.CreateWidthAttr(1.5)
    light.CreateHeightAttr(1.5)
    light.CreateIntensityAttr(20.0)
    light.AddTranslateOp().Set(Gf.Vec3d(0.0, y - 0.05, 0.0))
    light.AddRotateXOp().Set(90.0)  # a RectLight emits along its local -Z: down
    for name, pos in PROBES.items():
        probe = UsdGeom.Xform.Define(stage, f"/World/Probes/{name}")
        probe.AddTranslateOp().Set(Gf.Vec3d(*pos))
        probe.GetPrim().ApplyAPI("ShExpLightProbeAPI")
    centre, size, spacing, clearance = VOLUME
    volume = UsdGeom.Cube.Define(stage, "/World/ProbeVolume")
    volume.CreateSizeAttr(1.0)
    volume.CreatePurposeAttr(UsdGeom.Tokens.guide)
    volume.AddTranslateOp().Set(Gf.Vec3d(*centre))
    volume.AddScaleOp().Set(Gf.Vec3f(*size))
    prim = volume.GetPrim()
    prim.ApplyAPI("ShExpProbeVolumeAPI")
    prim.GetAttribute("shexp:volume:spacing").Set(Gf.Vec3f(*spacing))
    prim.GetAttribute("shexp:volume:clearance").Set(clearance)
    stage.GetRootLayer().Save()
    return path


def make_rooms(out_dir: str) -> list[str]:
    """Write both rooms into ``out_dir``; returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    return [make_room(os.path.join(out_dir, "room_single.usda"), False),
            make_room(os.path.join(out_dir, "room_double.usda"), True)]


if __name__ == "__main__":
    print("\n".join(make_rooms(sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, "rooms"))))
