"""Ray-cast captures of real USD stages against closed forms (real Embree, real EXR/PNG files)."""

from __future__ import annotations

import warnings

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

from usd_shexp.envmap import cubemap
from usd_shexp.capture.raycast import CaptureRenderer
from usd_shexp.capture.scene import SceneInputError
from usd_shexp.usd.scene.dome import dome_environment
from usd_shexp.usd.scene.scene_reader import SceneWarning, read_scene


# -- helpers -------------------------------------------------------------------------
def write_image(path, pixels, fmt=oiio.FLOAT):
    pixels = np.ascontiguousarray(pixels)
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], fmt)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(pixels)
    out.close()
    return str(path)


def latlong_dirs(h):
    """Texel-centre directions of an h x 2h lat-long, from method.md's formula."""
    lat = np.pi / 2 - (np.arange(h) + 0.5) * np.pi / h
    lon = np.pi - (np.arange(2 * h) + 0.5) * 2 * np.pi / (2 * h)
    lat, lon = np.meshgrid(lat, lon, indexing="ij")
    return np.stack([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)], -1)


def smooth_sky(d):
    """A smooth positive RGB radiance field of texture-frame directions [..., 3]."""
    return np.stack([1.0 + 0.5 * d[..., 0], 1.0 + 0.4 * d[..., 1], 1.2 + 0.3 * d[..., 2] * d[..., 1]], -1)


def new_stage(tmp_path, name="scene.usda", up="Y"):
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    UsdGeom.SetStageUpAxis(stage, up)
    return stage


def preview_material(stage, path, diffuse=(0.18, 0.18, 0.18), emissive=None, texture=None, source_cs=None):
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, f"{path}/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    if texture is None:
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    else:
        tex = UsdShade.Shader.Define(stage, f"{path}/Tex")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
        if source_cs:
            tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(source_cs)
        reader = UsdShade.Shader.Define(stage, f"{path}/St")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    if emissive is not None:
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def bind(prim, mat):
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(mat)


def ground(stage, path="/World/Ground", half=20.0, y=0.0, st=True):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([(-half, y, half), (half, y, half), (half, y, -half), (-half, y, -half)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])  # counter-clockwise seen from +Y: normal +Y
    if st:
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        pv.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    return mesh


# -- dome --------------------------------------------------------------------------------
def test_empty_stage_with_textured_dome_reproduces_the_dome(tmp_path):
    h = 64
    tex = write_image(tmp_path / "sky.exr", smooth_sky(latlong_dirs(h)).astype(np.float32))
    stage = new_stage(tmp_path)
    dome = UsdLux.DomeLight.Define(stage, "/Dome")
    dome.CreateTextureFileAttr(tex)
    dome.CreateIntensityAttr(3.0)
    dome.CreateExposureAttr(-1.0)
    dome.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    stage.Save()
    scale = 3.0 * 0.5 * np.array([1.0, 0.5, 0.25])
    r = CaptureRenderer(read_scene(stage))
    cube = r.capture([0, 0, 0], face_size=16)
    # reference: the texel-area mean of the analytic sky, 8 x 8 quadrature per texel
    fine = cubemap.texel_directions(128)
    w = cubemap.texel_solid_angles(128)[..., None]
    expected = ((smooth_sky(fine) * w).reshape(6, 16, 8, 16, 8, 3).sum((2, 4))
                / w.reshape(6, 16, 8, 16, 8, 1).sum((2, 4))) * scale
    assert cube.shape == (6, 16, 16, 3) and cube.dtype == np.float32
    assert np.abs(cube / expected - 1).max() < 0.01
    env = dome_environment(stage)
    assert env.layout == "latlong" and env.data.shape == (h, 2 * h, 3)
    np.testing.assert_allclose(env.data, smooth_sky(latlong_dirs(h)) * scale, rtol=1e-5)


def test_dome_without_texture_is_constant(tmp_path):
    stage = new_stage(tmp_path)
    dome = UsdLux.DomeLight.Define(stage, "/Dome")
    dome.CreateIntensityAttr(2.0)
    dome.CreateColorAttr(Gf.Vec3f(0.5, 1.0, 0.25))
    cube = CaptureRenderer(read_scene(stage)).capture([1, 2, 3], face_size=8)
    np.testing.assert_allclose(cube.reshape(-1, 3), np.broadcast_to([1.0, 2.0, 0.5], (6 * 64, 3)), rtol=1e-6)


def rot(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize(
    "up,schema,pole",
    [("Y", "DomeLight", "Y"), ("Z", "DomeLight", "Y"), ("Z", "DomeLight_1", "Z"), ("Y", "DomeLight_1", "Y")],
)
def test_dome_orientation_marked_texel(tmp_path, up, schema, pole):
    """A bright texel at (lat, lon) lands where UsdLux says, through the dome's transform."""
    h = 32
    img = np.full((h, 2 * h, 3), 0.01, np.float32)
    row, col = 9, 21
    img[row, col] = 1000.0
    tex = write_image(tmp_path / "mark.exr", img)
    lat = np.pi / 2 - (row + 0.5) * np.pi / h
    lon = np.pi - (col + 0.5) * np.pi / h
    d_tex = np.array([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)])
    # UsdLux DomeLight_1 doc: with a Z pole, +Y (lat +pi/2) -> +Z and +Z (lat 0, lon 0) -> -Y
    pole_rot = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]) if pole == "Z" else np.eye(3)
    stage = new_stage(tmp_path, up=up)
    light = (UsdLux.DomeLight_1 if schema == "DomeLight_1" else UsdLux.DomeLight).Define(stage, "/Dome")
    light.CreateTextureFileAttr(tex)
    xf = UsdGeom.Xformable(light)
    xf.AddRotateYOp().Set(40.0)
    xf.AddRotateXOp().Set(25.0)
    expected = rot("Y", 40.0) @ rot("X", 25.0) @ pole_rot @ d_tex
    env = dome_environment(stage)
    brightest = latlong_dirs(env.data.shape[0]).reshape(-1, 3)[np.argmax(env.data[..., 0])]
    assert np.degrees(np.arccos(np.clip(brightest @ expected, -1, 1))) < 360.0 / (2 * h)
    cube = CaptureRenderer(read_scene(stage)).capture([0, 0, 0], face_size=16)
    seen = cubemap.texel_directions(16).reshape(-1, 3)[np.argmax(cube[..., 0])]
    assert np.degrees(np.arccos(np.clip(seen @ expected, -1, 1))) < 8.0


# -- surfaces ------------------------------------------------------------------------------
@pytest.mark.slow
def test_closed_emitting_sphere_sums_bounces(tmp_path):
    """Inside a closed diffuse sphere: L = Le (1 + rho + ... + rho^b)."""
    stage = new_stage(tmp_path)
    sphere = UsdGeom.Sphere.Define(stage, "/World/Shell")
    sphere.CreateRadiusAttr(3.0)
    rho, le = np.array([0.5, 0.3, 0.8]), np.array([1.0, 2.0, 0.5])
    bind(sphere.GetPrim(), preview_material(stage, "/World/Looks/Shell", diffuse=rho, emissive=le))
    r = CaptureRenderer(read_scene(stage, segments=16))
    for b in (0, 1, 3):
        cube = r.capture([0.3, -0.2, 0.1], face_size=8, bounces=b)
        expected = le * sum(rho**k for k in range(b + 1))
        np.testing.assert_allclose(cube.reshape(-1, 3).mean(0), expected, rtol=2e-3)
        assert np.abs(cube.reshape(-1, 3) / expected - 1).max() < 0.01


def test_diffuse_plane_under_distant_light(tmp_path):
    """L = rho E cos(theta) / pi with E the DistantLight's normalized illuminance."""
    stage = new_stage(tmp_path)
    rho = np.array([0.6, 0.4, 0.2])
    bind(ground(stage).GetPrim(), preview_material(stage, "/World/Looks/Ground", diffuse=rho))
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(4.0)
    sun.CreateExposureAttr(1.0)
    sun.CreateNormalizeAttr(True)
    sun.CreateAngleAttr(0.5)
    UsdGeom.Xformable(sun).AddRotateXOp().Set(-60.0)  # +Z tipped toward +Y: 30 degrees from the zenith
    theta = np.radians(30.0)
    r = CaptureRenderer(read_scene(stage))
    cube = r.capture([0, 1.0, 0], face_size=8, bounces=0)
    below = cube[3].reshape(-1, 3)  # -Y face: all texels see the ground
    expected = rho * 8.0 * np.cos(theta) / np.pi
    assert np.abs(below / expected - 1).max() < 1e-3
    # the sun itself is in the capture: its illuminance is splatted into one texel
    sky = cube.reshape(-1, 3) * cubemap.texel_solid_angles(8).reshape(-1, 1)
    assert sky.sum(0)[0] == pytest.approx(8.0 + below[:, 0].mean() * 2 * np.pi, rel=0.05)


def test_textured_plane_srgb_png(tmp_path):
    """A two-colour 8-bit sRGB texture on the ground: linear albedo per half, via OpenColorIO."""
    img = np.zeros((4, 8, 3), np.uint8)
    img[:, :4] = (188, 188, 188)
    img[:, 4:] = (64, 128, 255)
    write_image(tmp_path / "albedo.png", img, oiio.UINT8)

    def srgb_to_linear(c):
        c = c / 255.0
        return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)

    stage = new_stage(tmp_path)
    bind(ground(stage, half=10).GetPrim(), preview_material(stage, "/World/Looks/T", texture="./albedo.png", source_cs="sRGB"))
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(3.0)
    sun.CreateAngleAttr(0.0)
    UsdGeom.Xformable(sun).AddRotateXOp().Set(-90.0)  # straight down
    stage.Save()
    r = CaptureRenderer(read_scene(stage))
    cube = r.capture([0, 0.5, 0], face_size=16, bounces=0)
    d = cubemap.texel_directions(16)[3]
    x = 0.5 * d[..., 0] / -d[..., 1]  # ground hit x; st.s = (x + 10) / 20
    left, right = cube[3][x < -0.5], cube[3][x > 0.5]
    np.testing.assert_allclose(left, np.broadcast_to(srgb_to_linear(np.array([188.0] * 3)) * 3 / np.pi, left.shape), rtol=2e-3)
    np.testing.assert_allclose(right, np.broadcast_to(srgb_to_linear(np.array([64.0, 128, 255])) * 3 / np.pi, right.shape), rtol=2e-3)


def test_disk_light_on_axis_irradiance(tmp_path):
    """A point on the axis of a disk light of radius R at height h: E = pi L R^2 / (R^2 + h^2)."""
    stage = new_stage(tmp_path)
    bind(ground(stage, half=3).GetPrim(), preview_material(stage, "/World/Looks/G", diffuse=(0.5, 0.5, 0.5)))
    disk = UsdLux.DiskLight.Define(stage, "/World/Disk")
    disk.CreateRadiusAttr(1.0)
    disk.CreateIntensityAttr(10.0)
    xf = UsdGeom.Xformable(disk)
    xf.AddTranslateOp().Set(Gf.Vec3d(0, 2.0, 0))
    xf.AddRotateXOp().Set(-90.0)  # local -Z (emission) -> world -Y
    r = CaptureRenderer(read_scene(stage), spacing=0.15, light_samples=64)
    cube = r.capture([0, 0.05, 0], face_size=16, bounces=0)
    centre = cube[3, 7:9, 7:9].reshape(-1, 3).mean(0)
    e = np.pi * 10.0 * 1.0 / (1.0 + 4.0)
    np.testing.assert_allclose(centre, 0.5 * e / np.pi, rtol=0.02)
    # the disk is visible overhead at its radiance
    assert cube[2, 8, 8] == pytest.approx(np.full(3, 10.0), rel=1e-6)


def test_normalized_sphere_light_irradiance(tmp_path):
    """A normalized sphere light of intensity I at distance d: E = pi L r^2 / d^2 = I / (4 d^2)."""
    stage = new_stage(tmp_path)
    bind(ground(stage, half=3).GetPrim(), preview_material(stage, "/World/Looks/G", diffuse=(0.8, 0.8, 0.8)))
    light = UsdLux.SphereLight.Define(stage, "/World/Bulb")
    light.CreateRadiusAttr(0.25)
    light.CreateIntensityAttr(50.0)
    light.CreateNormalizeAttr(True)
    UsdGeom.Xformable(light).AddTranslateOp().Set(Gf.Vec3d(0, 2.0, 0))
    r = CaptureRenderer(read_scene(stage), spacing=0.15)
    cube = r.capture([0, 0.05, 0], face_size=16, bounces=0)
    centre = cube[3, 7:9, 7:9].reshape(-1, 3).mean(0)
    np.testing.assert_allclose(centre, 0.8 * 50.0 / (4 * 4.0) / np.pi, rtol=0.02)
    # the light's power in the capture: L * Omega(sphere), Omega = 2 pi (1 - cos alpha)
    up = cube.reshape(-1, 3)[:, 0] * cubemap.texel_solid_angles(16).reshape(-1)
    dirs = cubemap.texel_directions(16).reshape(-1, 3)
    seen = up[dirs[:, 1] > 0.9].sum()
    omega = 2 * np.pi * (1 - np.sqrt(1 - (0.25 / 1.95) ** 2))  # 0.052 sr: splatted into one texel
    assert seen == pytest.approx(50.0 / (4 * np.pi * 0.0625) * omega, rel=1e-3)
    # close to the light it is resolved and ray cast: 0.61 sr
    near = r.capture([0, 1.5, 0], face_size=16, bounces=0).reshape(-1, 3)[:, 0]
    near = (near * cubemap.texel_solid_angles(16).reshape(-1))[dirs[:, 1] > 0.6].sum()
    omega = 2 * np.pi * (1 - np.sqrt(1 - (0.25 / 0.5) ** 2))
    assert near == pytest.approx(50.0 / (4 * np.pi * 0.0625) * omega, rel=0.03)


# -- composition -----------------------------------------------------------------------------
def test_composition_instances_payloads_visibility_purpose(tmp_path):
    shell = new_stage(tmp_path, "shell.usda")
    root = UsdGeom.Xform.Define(shell, "/Shell")
    s = UsdGeom.Sphere.Define(shell, "/Shell/Geo")
    s.CreateRadiusAttr(1.0)
    bind(s.GetPrim(), preview_material(shell, "/Shell/Looks/M", diffuse=(0.5, 0.5, 0.5), emissive=(2.0, 2.0, 2.0)))
    shell.SetDefaultPrim(root.GetPrim())
    shell.Save()

    stage = new_stage(tmp_path)
    for i, x in enumerate((0.0, 10.0)):
        p = stage.DefinePrim(f"/World/Shell{i}")
        p.GetReferences().AddReference("./shell.usda")
        p.SetInstanceable(True)
        UsdGeom.Xformable(p).AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
    payload = stage.DefinePrim("/World/Loaded")
    payload.GetPayloads().AddPayload("./shell.usda")
    UsdGeom.Xformable(payload).AddTranslateOp().Set(Gf.Vec3d(0, 10, 0))
    # an invisible and a proxy-purpose occluder around the first shell's centre must not count
    hidden = UsdGeom.Cube.Define(stage, "/World/Hidden")
    hidden.CreateSizeAttr(0.5)
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    proxy = UsdGeom.Cube.Define(stage, "/World/Proxy")
    proxy.CreateSizeAttr(0.4)
    proxy.CreatePurposeAttr(UsdGeom.Tokens.proxy)
    stage.Save()

    stage = Usd.Stage.Open(str(tmp_path / "scene.usda"))
    scene = read_scene(stage, segments=12)
    paths = sorted(m.path for m in scene.meshes)
    assert paths == ["/World/Loaded/Geo", "/World/Shell0/Geo", "/World/Shell1/Geo"]
    r = CaptureRenderer(scene)
    for centre in ([0, 0, 0], [10, 0, 0], [0, 10, 0]):
        cube = r.capture(centre, face_size=8, bounces=1)
        np.testing.assert_allclose(cube.reshape(-1, 3).mean(0), [3.0, 3.0, 3.0], rtol=5e-3)
    unloaded = Usd.Stage.Open(str(tmp_path / "scene.usda"), Usd.Stage.LoadNone)
    assert sorted(m.path for m in read_scene(unloaded, segments=12).meshes) == ["/World/Shell0/Geo", "/World/Shell1/Geo"]


def test_zup_stage_geometry_stays_in_stage_frame(tmp_path):
    stage = new_stage(tmp_path, up="Z")
    mesh = UsdGeom.Mesh.Define(stage, "/Floor")
    mesh.CreatePointsAttr([(-5, -5, 0), (5, -5, 0), (5, 5, 0), (-5, 5, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    bind(mesh.GetPrim(), preview_material(stage, "/Looks/F", diffuse=(0.5, 0.5, 0.5), emissive=(1, 0, 0)))
    cube = CaptureRenderer(read_scene(stage)).capture([0, 0, 1], face_size=8, bounces=0)
    np.testing.assert_allclose(cube[5].reshape(-1, 3), np.broadcast_to([1, 0, 0], (64, 3)), atol=1e-6)  # -Z face
    np.testing.assert_allclose(cube[4], 0.0)


# -- probe placement helpers -----------------------------------------------------------------
def test_inside_and_distance_to_geometry(tmp_path):
    stage = new_stage(tmp_path)
    UsdGeom.Cube.Define(stage, "/Box").CreateSizeAttr(2.0)
    r = CaptureRenderer(read_scene(stage))
    pts = np.array([[0, 0, 0], [0.5, 0.2, -0.3], [3, 0, 0], [2, 2, 0], [0, -1.5, 0]], float)
    assert r.inside_geometry(pts).tolist() == [True, True, False, False, False]
    np.testing.assert_allclose(r.distance_to_geometry(pts), [1.0, 0.5, 2.0, np.sqrt(2.0), 0.5], atol=1e-9)


@pytest.mark.slow
def test_capture_is_deterministic_and_hash_tracks_content(tmp_path):
    stage = new_stage(tmp_path)
    bind(ground(stage).GetPrim(), preview_material(stage, "/Looks/G", diffuse=(0.3, 0.3, 0.3)))
    UsdLux.DomeLight.Define(stage, "/Dome").CreateIntensityAttr(1.0)
    scene = read_scene(stage)
    a = CaptureRenderer(scene).capture([0, 1, 0], face_size=8, seed=3, jitter=True)
    b = CaptureRenderer(read_scene(stage)).capture([0, 1, 0], face_size=8, seed=3, jitter=True)
    assert np.array_equal(a, b)
    c = CaptureRenderer(read_scene(stage))
    c.set_irradiance(1, CaptureRenderer(scene).irradiance(1))
    assert np.array_equal(c.capture([0, 1, 0], face_size=8, seed=3, jitter=True), a)
    # sky light on the ground: E = pi L_dome (unoccluded upper hemisphere) -> L = rho L_dome
    np.testing.assert_allclose(a[3].reshape(-1, 3), 0.3, rtol=0.02)
    h0 = scene.content_hash()
    assert h0 == read_scene(stage).content_hash()
    UsdLux.DomeLight(stage.GetPrimAtPath("/Dome")).GetIntensityAttr().Set(2.0)
    assert read_scene(stage).content_hash() != h0


# -- bad input -------------------------------------------------------------------------------
def test_missing_dome_texture_names_prim_and_file(tmp_path):
    stage = new_stage(tmp_path)
    UsdLux.DomeLight.Define(stage, "/Env/Sky").CreateTextureFileAttr("./nowhere.exr")
    with pytest.raises(SceneInputError, match=r"/Env/Sky.*nowhere\.exr"):
        read_scene(stage)
    with pytest.raises(SceneInputError, match=r"/Env/Sky.*nowhere\.exr"):
        dome_environment(stage)


def test_missing_texture_and_unsupported_shader_warn_with_default(tmp_path):
    stage = new_stage(tmp_path)
    g = ground(stage, "/World/A")
    bind(g.GetPrim(), preview_material(stage, "/Looks/Missing", texture="./gone.png"))
    b = ground(stage, "/World/B", y=1.0)
    mat = UsdShade.Material.Define(stage, "/Looks/Mtlx")
    sh = UsdShade.Shader.Define(stage, "/Looks/Mtlx/Std")
    sh.CreateIdAttr("ND_standard_surface_surfaceshader")
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    bind(b.GetPrim(), mat)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = read_scene(stage)
    msgs = [str(w.message) for w in caught if issubclass(w.category, SceneWarning)]
    assert any("/Looks/Missing/Tex" in m and "gone.png" in m for m in msgs), msgs
    assert any("/World/B" in m and "ND_standard_surface_surfaceshader" in m for m in msgs), msgs
    mats = {m.path: scene.materials[m.material[0]] for m in scene.meshes}
    assert mats["/World/B"].name == "<default>"
    assert mats["/World/A"].texture is None


def test_degenerate_and_broken_meshes(tmp_path):
    stage = new_stage(tmp_path)
    m = UsdGeom.Mesh.Define(stage, "/World/Sliver")
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)])
    m.CreateFaceVertexCountsAttr([3, 2])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 2, 3])
    with pytest.warns(SceneWarning, match=r"/World/Sliver.*degenerate"):
        scene = read_scene(stage)
    assert scene.triangle_count == 1
    bad = UsdGeom.Mesh.Define(stage, "/World/Broken")
    bad.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    bad.CreateFaceVertexCountsAttr([3])
    bad.CreateFaceVertexIndicesAttr([0, 1, 7])
    with pytest.raises(SceneInputError, match=r"/World/Broken.*faceVertexIndices"), warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        read_scene(stage)


# -- dense geometry and point instancers -------------------------------------------------------
def test_irradiance_samples_are_bounded_by_space_not_vertex_count():
    """A 1 m plane as 2 triangles and as 45,000: the same lighting, about as many samples.

    Under a distant light at 30 degrees from the normal with nothing to shadow
    it, E = E_n cos(30) exactly on the lit side and 0 behind it (closed form).
    The dense plane's samples are (cell, normal) clusters of pitch spacing / 2:
    at most (1 / (spacing / 2) + 1)^2 of them, however many vertices it has.
    """
    from usd_shexp.capture.scene import DistantLight, Mesh, Scene

    def plane(n):
        x = np.linspace(-0.5, 0.5, n + 1)
        gx, gz = np.meshgrid(x, x, indexing="ij")
        v = np.stack([gx, np.zeros_like(gx), gz], -1).reshape(-1, 3)
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        a = (i * (n + 1) + j).ravel()
        f = np.concatenate([np.stack([a, a + 1, a + n + 2], -1), np.stack([a, a + n + 2, a + n + 1], -1)])
        return Mesh("/Plane", v, f, 0)

    sun = DistantLight("/Sun", [0.0, np.cos(np.radians(30)), np.sin(np.radians(30))], [2.0, 2.0, 2.0], angle=0.0)
    spacing = 0.1
    out = {}
    for n in (1, 150):
        r = CaptureRenderer(Scene(meshes=[plane(n)], distant_lights=[sun]), spacing=spacing, gather_samples=16)
        e = r.irradiance(1)
        out[n] = (len(r.sample_pos), len(r.faces), e)
        _, _, rows, cols, w = r._gather
        assert len(rows) <= 2 * len(r.sample_pos) * 16 and rows.dtype == np.int32 and w.dtype == np.float32
    (s_coarse, f_coarse, e_coarse), (s_dense, f_dense, e_dense) = out[1], out[150]
    assert f_dense == 45_000 and f_dense > 50 * f_coarse  # the 2-triangle plane is refined to the spacing
    assert s_dense <= (1 / (spacing / 2) + 1) ** 2 and s_dense <= 3 * s_coarse
    for e in (e_coarse, e_dense):
        np.testing.assert_allclose(e[0], 2.0 * np.cos(np.radians(30)), rtol=1e-9)  # lit side, no occluder
        np.testing.assert_allclose(e[1], 0.0, atol=1e-12)  # the back sees neither the sun nor any surface


def test_point_instancer_draws_each_prototype_at_each_instance(tmp_path):
    stage = new_stage(tmp_path)
    inst = UsdGeom.PointInstancer.Define(stage, "/World/Boxes")
    inst.AddTranslateOp().Set(Gf.Vec3d(0.0, 10.0, 0.0))
    proto = UsdGeom.Cube.Define(stage, "/World/Boxes/Protos/Box")
    proto.CreateSizeAttr(2.0)
    proto.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.0, 0.0))  # the prototype root's own transform is kept
    inst.CreatePrototypesRel().SetTargets([proto.GetPath()])
    positions = np.array([[0, 0, 0], [5, 0, 0], [0, 0, -7]], np.float32)
    inst.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(positions))
    inst.CreateScalesAttr(Vt.Vec3fArray([(1, 1, 1), (2, 2, 2), (1, 1, 1)]))
    inst.CreateProtoIndicesAttr([0, 0, 0])
    scene = read_scene(stage)
    assert [m.path for m in scene.meshes] == [f"/World/Boxes/Protos/Box[{k}]" for k in range(3)]
    for mesh, p, s in zip(scene.meshes, positions, (1, 2, 1)):
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        # world = instancer (y + 10) * instance (scale s, then position p) * prototype (y + 1, size 2)
        centre = np.array([0.0, 10.0, 0.0]) + p + s * np.array([0.0, 1.0, 0.0])
        np.testing.assert_allclose((lo + hi) / 2, centre, atol=1e-9)
        np.testing.assert_allclose(hi - lo, [2.0 * s] * 3, atol=1e-9)
