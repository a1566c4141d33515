"""Generate a dense test stage procedurally: ~400k faces, point instancers, a 50-probe volume.

For memory and output checks of the bake on an asset of realistic density (it
is not committed: run it into a scratch folder).  Y up, metres:

* ``/World/Ground``: a 200 x 200 quad height field (80,000 triangles);
* ``/World/Rocks``: a UsdGeomPointInstancer of 50 icospheres of 5,120
  triangles each (256,000 triangles);
* ``/World/Posts``: 24 instanceable references to ``post.usda`` (a 64-sided
  cylinder and a sphere), i.e. instance proxies;
* ``/World/Looks/Clay``: a material that references a MaterialX document
  (``clay.mtlx``), which usd-core cannot read (a real exporter's habit),
  falling back to its UsdPreviewSurface;
* a DomeLight with a procedural sky, a DistantLight sun;
* ``/World/ProbeVolume``: 5 x 2 x 5 = 50 probes over the middle.

    python samples/make_dense.py OUT_DIR
"""

from __future__ import annotations

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from usd_shexp.plugins import register_plugins  # noqa: E402

register_plugins()

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade, Vt  # noqa: E402

from usd_shexp.envmap import latlong  # noqa: E402

sys.path.insert(0, HERE)
from make_courtyard import preview_material  # noqa: E402
from usd_shexp.envmap.environment import Environment  # noqa: E402


def _mesh(stage, path: str, vertices, faces) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(vertices, np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), faces.shape[1], np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(faces, np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = np.min(vertices, 0), np.max(vertices, 0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    return mesh


def make_post(path: str) -> None:
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = UsdGeom.Xform.Define(stage, "/Post")
    stage.SetDefaultPrim(root.GetPrim())
    cyl = UsdGeom.Cylinder.Define(stage, "/Post/Pole")
    cyl.CreateRadiusAttr(0.15)
    cyl.CreateHeightAttr(3.0)
    cyl.CreateAxisAttr(UsdGeom.Tokens.y)
    cyl.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.5, 0.0))
    ball = UsdGeom.Sphere.Define(stage, "/Post/Lamp")
    ball.CreateRadiusAttr(0.3)
    ball.AddTranslateOp().Set(Gf.Vec3d(0.0, 3.2, 0.0))
    stage.GetRootLayer().Save()


def make_dense(out_dir: str, grid: int = 200, rocks: int = 50, posts: int = 24) -> str:
    """Write the dense stage (module doc) into ``out_dir``; returns its path."""
    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(7)
    d = latlong.texel_directions(32, 64)
    sky = np.clip(0.3 + 0.9 * d[..., 1:2], 0.05, None) * np.array([0.6, 0.75, 1.0])
    Environment.from_latlong(sky.astype(np.float32)).save(os.path.join(out_dir, "sky.exr"))
    with open(os.path.join(out_dir, "clay.mtlx"), "w") as fh:
        fh.write('<?xml version="1.0"?>\n<materialx version="1.38"><surfacematerial name="Clay"/></materialx>\n')
    make_post(os.path.join(out_dir, "post.usda"))

    path = os.path.join(out_dir, "dense.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    UsdGeom.Scope.Define(stage, "/World/Looks")
    clay = preview_material(stage, "/World/Looks/Clay", (0.55, 0.45, 0.35))
    clay.GetPrim().GetReferences().AddReference("./clay.mtlx", "/MaterialX/Materials/Clay")
    stone = preview_material(stage, "/World/Looks/Stone", (0.4, 0.4, 0.42))

    x = np.linspace(-20.0, 20.0, grid + 1)
    gx, gz = np.meshgrid(x, x, indexing="ij")
    gy = 0.15 * np.sin(gx * 0.7) * np.cos(gz * 0.5)
    verts = np.stack([gx, gy, gz], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(grid), np.arange(grid), indexing="ij")
    a = (i * (grid + 1) + j).ravel()
    quads = np.stack([a, a + 1, a + grid + 2, a + grid + 1], -1)  # +y facing
    ground = _mesh(stage, "/World/Ground", verts, quads)
    UsdShade.MaterialBindingAPI.Apply(ground.GetPrim()).Bind(clay)

    inst = UsdGeom.PointInstancer.Define(stage, "/World/Rocks")
    ico = trimesh.creation.icosphere(subdivisions=4, radius=0.6)
    rock = _mesh(stage, "/World/Rocks/Prototypes/Rock", ico.vertices, ico.faces)
    UsdShade.MaterialBindingAPI.Apply(rock.GetPrim()).Bind(stone)
    inst.CreatePrototypesRel().SetTargets([rock.GetPath()])
    pos = np.stack([rng.uniform(-18, 18, rocks), np.full(rocks, 0.3), rng.uniform(-18, 18, rocks)], -1)
    inst.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(pos.astype(np.float32)))
    inst.CreateProtoIndicesAttr(Vt.IntArray([0] * rocks))
    inst.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(rng.uniform(0.6, 1.6, (rocks, 3)).astype(np.float32)))

    UsdGeom.Scope.Define(stage, "/World/Posts")
    for k in range(posts):
        post = UsdGeom.Xform.Define(stage, f"/World/Posts/Post{k:02d}")
        post.GetPrim().GetReferences().AddReference("./post.usda")
        post.GetPrim().SetInstanceable(True)
        angle = 2 * np.pi * k / posts
        post.AddTranslateOp().Set(Gf.Vec3d(14 * np.cos(angle), 0.0, 14 * np.sin(angle)))

    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateTextureFileAttr("./sky.exr")
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(3.0)
    sun.AddRotateXYZOp().Set(Gf.Vec3f(-50.0, 30.0, 0.0))

    volume = UsdGeom.Cube.Define(stage, "/World/ProbeVolume")
    volume.CreateSizeAttr(1.0)
    volume.CreatePurposeAttr(UsdGeom.Tokens.guide)
    volume.AddTranslateOp().Set(Gf.Vec3d(0.0, 2.0, 0.0))
    volume.AddScaleOp().Set(Gf.Vec3f(24.0, 2.0, 24.0))
    prim = volume.GetPrim()
    prim.ApplyAPI("ShExpProbeVolumeAPI")
    prim.GetAttribute("shexp:volume:spacing").Set(Gf.Vec3f(6.0, 2.0, 6.0))
    prim.GetAttribute("shexp:volume:clearance").Set(0.2)
    stage.GetRootLayer().Save()
    return path


if __name__ == "__main__":
    print(make_dense(sys.argv[1]))
