"""A USD stage as a renderable :class:`~usd_shexp.capture.scene.Scene` (world space, one time code).

What is read, honouring composition as a user sees it (payloads must be
loaded by the caller; inactive prims are skipped; instance proxies are
visited, so instanced geometry appears at every instance):

* geometry: ``UsdGeomMesh`` (polygons fan-triangulated, holes dropped,
  ``leftHanded`` orientation and mirroring transforms re-wound) and the
  implicit shapes Sphere, Cube, Cylinder, Cone, Capsule and Plane, tessellated
  with trimesh; UsdGeomPointInstancer prototypes at every instance;
  ``doubleSided`` (for probe placement; shading is two-sided anyway); world transforms from ``UsdGeom.XformCache``; only prims of
  purpose ``default`` or ``render`` whose computed visibility is not
  ``invisible``;
* materials: ``UsdShadeMaterialBindingAPI.ComputeBoundMaterial`` (purpose
  ``full``, falling back to all-purpose; ``materialBind`` GeomSubsets too) ->
  UsdPreviewSurface ``diffuseColor`` (a constant, or a ``UsdUVTexture`` whose
  ``st`` reads a primvar through ``UsdPrimvarReader_float2``; ``scale``,
  ``bias``, ``wrapS``/``wrapT``, ``sourceColorSpace`` through OpenColorIO) and
  ``emissiveColor`` (constant; a texture contributes its mean).  Prims with no
  material, or a surface that is not UsdPreviewSurface, get the default 18 %
  grey (:data:`usd_shexp.capture.scene.DEFAULT_ALBEDO`) with a warning.  Everything
  else of UsdPreviewSurface (specular, metallic, roughness, opacity, normal
  maps) is ignored: surfaces are Lambertian and opaque;
* lights: DomeLight / DomeLight_1 (:mod:`usd_shexp.usd.scene.dome`), DistantLight,
  SphereLight, RectLight, DiskLight with UsdLux's intensity, exposure, color,
  colour temperature and normalize semantics (:mod:`usd_shexp.capture.scene`).  Other
  light types are skipped with a warning.

Every warning and error names the prim path (and the file, for textures).
"""

from __future__ import annotations

import warnings

import numpy as np
from pxr import Usd, UsdGeom, UsdLux, UsdShade

from usd_shexp.capture.scene import (
    DiskLight,
    DistantLight,
    Mesh,
    RectLight,
    Scene,
    SceneInputError,
    SceneWarning,
    SphereLight,
    area_light_radiance,
    distant_light_illuminance,
)
from usd_shexp.usd.scene.dome import dome_lights, prim_emission
from usd_shexp.usd.scene.material_reader import MaterialTable

_RENDERABLE_PURPOSES = (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)


def _warn(msg: str) -> None:
    warnings.warn(msg, SceneWarning, stacklevel=3)


def _world(cache: UsdGeom.XformCache, prim: Usd.Prim) -> np.ndarray:
    """Local-to-world ``(4, 4)`` in column convention (``p_w = M @ [p, 1]``)."""
    return np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).T


def _transform(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ m[:3, :3].T + m[:3, 3]


# -- geometry ---------------------------------------------------------------------
def _triangulate(counts: np.ndarray, indices: np.ndarray, holes: np.ndarray, path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fan triangles ``(T, 3)`` of point indices, their face-vertex indices ``(T, 3)`` and source face ``(T,)``."""
    counts = np.asarray(counts, np.int64)
    if counts.sum() != len(indices):
        raise SceneInputError(f"{path}: faceVertexCounts sum to {counts.sum()} but faceVertexIndices has {len(indices)} entries")
    bad = counts < 3
    if bad.any():
        _warn(f"{path}: skipped {int(bad.sum())} degenerate face(s) with fewer than 3 vertices")
    keep = ~bad
    if len(holes):
        keep[np.asarray(holes, np.int64)[(np.asarray(holes) >= 0) & (np.asarray(holes) < len(counts))]] = False
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = np.where(keep, counts - 2, 0)
    face = np.repeat(np.arange(len(counts)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # fan index within the face
    fv = np.stack([starts[face], starts[face] + k + 1, starts[face] + k + 2], -1)
    return np.asarray(indices, np.int64)[fv], fv, face


def _corner_values(values: np.ndarray, interp: str, tri_points, fv, face) -> np.ndarray:
    """Primvar ``values`` ``(n, C)`` of ``interp`` per triangle corner ``(T, 3, C)``."""
    if interp in ("vertex", "varying"):
        return values[tri_points]
    if interp == "faceVarying":
        return values[fv]
    if interp == "uniform":
        return np.repeat(values[face][:, None], 3, axis=1)
    return np.broadcast_to(values[0], (len(face), 3, values.shape[1])).copy()


def _mesh_arrays(prim: Usd.Prim, time, varname: str):
    mesh = UsdGeom.Mesh(prim)
    path = str(prim.GetPath())
    points = mesh.GetPointsAttr().Get(time)
    counts = mesh.GetFaceVertexCountsAttr().Get(time)
    indices = mesh.GetFaceVertexIndicesAttr().Get(time)
    if points is None or len(points) == 0 or counts is None or indices is None or len(counts) == 0:
        _warn(f"{path}: mesh has no points or faces; skipped")
        return None
    pts = np.asarray(points, np.float64)
    if not np.all(np.isfinite(pts)):
        raise SceneInputError(f"{path}: points contain NaN or Inf")
    indices = np.asarray(indices, np.int64)
    if len(indices) and (indices.min() < 0 or indices.max() >= len(pts)):
        raise SceneInputError(f"{path}: faceVertexIndices reference points outside 0..{len(pts) - 1}")
    holes = np.asarray(mesh.GetHoleIndicesAttr().Get(time) or [], np.int64)
    tri, fv, face = _triangulate(np.asarray(counts), indices, holes, path)
    if len(tri) == 0:
        _warn(f"{path}: mesh has no usable faces; skipped")
        return None
    st = None
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(varname)
    if pv and pv.HasValue():
        values = pv.ComputeFlattened(time)
        interp = pv.GetInterpolation()
        if values is not None:
            values = np.asarray(values, np.float64).reshape(len(values), -1)[:, :2]
            need = {"vertex": len(pts), "varying": len(pts), "faceVarying": len(indices), "uniform": len(counts)}.get(interp, 1)
            if len(values) < need:
                _warn(f"{path}: primvars:{varname} has {len(values)} values, {interp} needs {need}; textures ignored here")
            else:
                st = _corner_values(values, interp, tri, fv, face)
    return pts, tri, face, st, mesh.GetOrientationAttr().Get(time)


def _implicit(prim: Usd.Prim, time, segments: int):
    """Tessellated implicit shape in its local frame: ``(vertices, faces)`` or None."""
    import trimesh

    def axis_rot(axis: str) -> np.ndarray:  # trimesh builds along +Z
        if axis == "X":
            return np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)
        if axis == "Y":
            return np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
        return np.eye(3)

    g = lambda n: prim.GetAttribute(n).Get(time)  # noqa: E731
    if prim.IsA(UsdGeom.Sphere):
        m = trimesh.creation.uv_sphere(radius=float(g("radius")), count=[segments, segments])
        return m.vertices, m.faces
    if prim.IsA(UsdGeom.Cube):
        m = trimesh.creation.box(extents=[float(g("size"))] * 3)
        return m.vertices, m.faces
    if prim.IsA(UsdGeom.Cylinder) or prim.IsA(UsdGeom.Cone) or prim.IsA(UsdGeom.Capsule):
        r, h = float(g("radius")), float(g("height"))
        if prim.IsA(UsdGeom.Cylinder):
            m = trimesh.creation.cylinder(radius=r, height=h, sections=segments)
        elif prim.IsA(UsdGeom.Cone):
            m = trimesh.creation.cone(radius=r, height=h, sections=segments)
            m.apply_translation([0, 0, -h / 2])  # USD: centred, apex at +h/2
        else:
            m = trimesh.creation.capsule(height=h, radius=r, count=[segments, segments])
        return m.vertices @ axis_rot(g("axis")).T, m.faces
    if prim.IsA(UsdGeom.Plane):
        w, ln = float(g("width")), float(g("length"))
        axis = g("axis")
        u = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]  # (width axis, length axis) in the plane
        v = np.zeros((4, 3))
        v[:, u[0]] = [-w / 2, w / 2, w / 2, -w / 2]
        v[:, u[1]] = [-ln / 2, -ln / 2, ln / 2, ln / 2]
        return v, np.array([[0, 1, 2], [0, 2, 3]])
    return None


_IMPLICIT = (UsdGeom.Sphere, UsdGeom.Cube, UsdGeom.Cylinder, UsdGeom.Cone, UsdGeom.Capsule, UsdGeom.Plane)


def _bound_material(prim: Usd.Prim):
    api = UsdShade.MaterialBindingAPI(prim)
    return api.ComputeBoundMaterial(UsdShade.Tokens.full)[0]


# -- lights ------------------------------------------------------------------------
def _read_light(prim: Usd.Prim, time, m: np.ndarray, scene: Scene) -> None:
    path = str(prim.GetPath())
    emission = prim_emission(prim, time)
    normalize = bool(UsdLux.LightAPI(prim).GetNormalizeAttr().Get(time))
    a = m[:3, :3]
    if prim.IsA(UsdLux.DistantLight):
        angle = float(UsdLux.DistantLight(prim).GetAngleAttr().Get(time))
        scene.distant_lights.append(
            DistantLight(path, a @ np.array([0.0, 0.0, 1.0]), distant_light_illuminance(emission, normalize, angle), angle))
    elif prim.IsA(UsdLux.SphereLight):
        r = float(UsdLux.SphereLight(prim).GetRadiusAttr().Get(time)) * abs(np.linalg.det(a)) ** (1 / 3)
        area = 4 * np.pi * r * r
        scene.sphere_lights.append(SphereLight(path, m[:3, 3], r, _area_radiance(emission, normalize, area, path)))
    elif prim.IsA(UsdLux.RectLight):
        lt = UsdLux.RectLight(prim)
        w, h = float(lt.GetWidthAttr().Get(time)), float(lt.GetHeightAttr().Get(time))
        if lt.GetTextureFileAttr().Get(time):
            _warn(f"{path}: RectLight inputs:texture:file is not supported; the light emits its colour uniformly")
        light = RectLight(path, m, np.zeros(3), width=w, height=h)
        light.radiance = _area_radiance(emission, normalize, light.area, path)
        scene.rect_lights.append(light)
    elif prim.IsA(UsdLux.DiskLight):
        r = float(UsdLux.DiskLight(prim).GetRadiusAttr().Get(time))
        light = DiskLight(path, m, np.zeros(3), radius=r)
        light.radiance = _area_radiance(emission, normalize, light.area, path)
        scene.disk_lights.append(light)
    elif not (prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1)):
        _warn(f"{path}: light type {prim.GetTypeName() or 'LightAPI'} is not supported by the ray-cast capture; skipped")


def _area_radiance(emission, normalize, area, path):
    try:
        return area_light_radiance(emission, normalize, area)
    except ValueError as exc:
        raise SceneInputError(f"{path}: {exc}") from None


# -- the reader ------------------------------------------------------------------
def _gprim_meshes(prim, time, table, segments: int, worlds) -> list[Mesh]:
    """The Mesh or implicit shape ``prim`` placed by each world matrix of ``worlds`` ``[(4, 4), ...]``."""
    path = str(prim.GetPath())
    mat = table.lookup(_bound_material(prim), path)
    orientation = None
    if prim.IsA(UsdGeom.Mesh):
        varname = table.primvar.get(mat, "st")
        arrays = _mesh_arrays(prim, time, varname)
        if arrays is None:
            return []
        pts, tri, face, st, orientation = arrays
        mats = np.full(len(tri), mat, np.int32)
        for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
            idx = np.asarray(subset.GetIndicesAttr().Get(time) or [], np.int64)
            sub_mat = table.lookup(UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial(UsdShade.Tokens.full)[0], str(subset.GetPath()))
            mats[np.isin(face, idx)] = sub_mat
        if st is None and any(table.scene_materials[i].texture is not None for i in np.unique(mats)):
            _warn(f"{path}: bound material is textured but the mesh has no usable primvars:{varname}; texture read at st = (0, 0)")
    else:
        pts, tri = _implicit(prim, time, segments)
        st, mats = None, np.full(len(tri), mat, np.int32)
    double = bool(UsdGeom.Gprim(prim).GetDoubleSidedAttr().Get(time))
    out = []
    for k, m in enumerate(worlds):
        flip = (np.linalg.det(m[:3, :3]) < 0) ^ (orientation == UsdGeom.Tokens.leftHanded)
        t, s_ = (tri[:, ::-1], None if st is None else st[:, ::-1]) if flip else (tri, st)
        name = path if len(worlds) == 1 and k == 0 else f"{path}[{k}]"
        out.append(Mesh(name, _transform(m, pts), t, mats, s_, double))
    return out


def _instancer_meshes(prim, time, cache, table, segments: int) -> list[Mesh]:
    """The geometry a UsdGeomPointInstancer draws: every prototype's gprims at every instance.

    Instance ``i`` of prototype ``protoIndices[i]`` places a gprim ``g`` of that
    prototype at ``M_world(instancer) M_instance(i) M(g relative to the prototype root)``;
    ``M_instance`` (``ComputeInstanceTransformsAtTime``) includes the
    prototype root's own transform and honours positions, orientations,
    scales, invisibleIds and the mask.
    """
    instancer = UsdGeom.PointInstancer(prim)
    protos = instancer.GetPrototypesRel().GetTargets()
    indices = np.asarray(instancer.GetProtoIndicesAttr().Get(time) or [], np.int64)
    if not protos or not len(indices):
        return []
    xforms = instancer.ComputeInstanceTransformsAtTime(time, time)
    inst = np.array([np.array(x, dtype=np.float64).T for x in xforms]) if xforms else np.zeros((0, 4, 4))
    ids = np.asarray(instancer.ComputeMaskAtTime(time) or [True] * len(indices), bool)[: len(indices)]
    base = _world(cache, prim)
    out = []
    stage = prim.GetStage()
    for p_index, proto_path in enumerate(protos):
        proto = stage.GetPrimAtPath(proto_path)
        chosen = np.flatnonzero((indices == p_index) & ids)[: len(inst)]
        if not proto or not len(chosen):
            continue
        to_proto = np.linalg.inv(_world(cache, proto))  # the instance transforms hold the root's own xform
        it = iter(Usd.PrimRange(proto, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
        for g in it:
            img = UsdGeom.Imageable(g)
            if img and (img.ComputeVisibility(time) == UsdGeom.Tokens.invisible
                        or img.ComputePurpose() not in _RENDERABLE_PURPOSES):
                it.PruneChildren()
                continue
            if not (g.IsA(UsdGeom.Mesh) or any(g.IsA(t) for t in _IMPLICIT)):
                continue
            rel = to_proto @ _world(cache, g)
            out += _gprim_meshes(g, time, table, segments, [base @ inst[i] @ rel for i in chosen])
    return out


def read_scene(stage: Usd.Stage, time=Usd.TimeCode.Default(), segments: int = 32) -> Scene:
    """Read ``stage`` at ``time`` into a world-space :class:`~usd_shexp.capture.scene.Scene`.

    ``segments``: tessellation of the round implicit shapes (around and along).
    Problems that can be worked around are :class:`SceneWarning` warnings;
    broken input raises :class:`~usd_shexp.capture.scene.SceneInputError`.  Both name the prim.
    """
    cache = UsdGeom.XformCache(time)
    scene = Scene()
    table = MaterialTable(time)
    scene.materials = table.scene_materials
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        img = UsdGeom.Imageable(prim)
        if img:
            if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible or img.ComputePurpose() not in _RENDERABLE_PURPOSES:
                it.PruneChildren()
                continue
        is_gprim = prim.IsA(UsdGeom.Gprim)
        if prim.HasAPI(UsdLux.LightAPI):
            if not is_gprim:
                _read_light(prim, time, _world(cache, prim), scene)
                continue
            _warn(f"{prim.GetPath()}: LightAPI on geometry (mesh lights) is not supported as a light; "
                  "the geometry is read with its material's emissiveColor")
        if prim.IsA(UsdGeom.PointInstancer):
            scene.meshes += _instancer_meshes(prim, time, cache, table, segments)
            it.PruneChildren()  # prototypes are drawn through the instancer only
            continue
        if not (prim.IsA(UsdGeom.Mesh) or any(prim.IsA(t) for t in _IMPLICIT)):
            continue
        scene.meshes += _gprim_meshes(prim, time, table, segments, [_world(cache, prim)])
    scene.domes = dome_lights(stage, time, cache)
    return scene
