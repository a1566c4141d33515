"""`usd-shexp export`: the probe buffer, the manifest, the DFG files, bad input.

Real stages written with usd-core, real files read back: the buffer with an
independent reader written from the layout table (tests/engine_fixtures.py,
the struct module, not the writer's code), the EXR through OpenImageIO.
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct

import numpy as np
import pytest

from usd_shexp.plugins import register_plugins

register_plugins()

import OpenImageIO as oiio  # noqa: E402
from pxr import Gf, Usd, UsdGeom  # noqa: E402

from engine_fixtures import AUTHORED, EMPTY_CELL, probe_stage, random_probe, read_buffer, volume_grid  # noqa: E402
from usd_shexp.model.brdf import dfg_table  # noqa: E402
from usd_shexp.cli import main  # noqa: E402
from usd_shexp.export import SHADER_PATH  # noqa: E402
from usd_shexp.export.shader_source import specialised_shader  # noqa: E402
from usd_shexp.export.probe_buffer import (
    BufferLayout,
    layout_of,
    light_rows,
    pack_probes,
    pack_records,
    probe_coefficients,
    unpack_records,
)
from usd_shexp.usd.export_stage import ExportError, export_stage  # noqa: E402
from usd_shexp.usd.probe_io import read_probe, write_probe  # noqa: E402

FILES = ["dfg.exr", "dfg.f32", "probes.json", "probes.shexp", "shexp.glsl", "volume_0.rgba16f"]  # the fixture has one volume


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene")
    probes = probe_stage(str(folder / "scene.usda"), seed=2)
    return str(folder / "scene.usda"), probes


def exported(scene, tmp_path, dtype):
    path, probes = scene
    summary = export_stage(path, str(tmp_path / dtype), dtype=dtype)
    manifest = json.loads((tmp_path / dtype / "probes.json").read_text())
    return summary, manifest, read_buffer((tmp_path / dtype / "probes.shexp").read_bytes()), probes


def stage_coefficients(probe) -> np.ndarray:
    blocks = [probe.p, probe.q] + ([probe.t] if getattr(probe, "t_degree", -1) >= 0 else [])
    return np.concatenate(blocks).astype(np.float64)


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_buffer_reads_back_with_an_independent_reader(scene, tmp_path, dtype):
    summary, manifest, buf, probes = exported(scene, tmp_path, dtype)
    count = len(probes)
    assert (buf["version"], buf["count"], buf["p_degree"], buf["q_degree"]) == (1, count, 4, 2)
    assert buf["scalar"] == {"float32": 1, "float16": 2}[dtype] and buf["offset"] == 64
    assert buf["stride"] % 16 == 0 and buf["stride"] == {"float32": 416, "float16": 224}[dtype]
    assert buf["size"] == 64 + count * buf["stride"] == summary.binary_bytes
    assert buf["alpha_range"] == (0.25, 1.0) and buf["attenuation"] == (0.5, 0.5, 0.5) and buf["t_degree"] == -1
    assert buf["flags"] == 1  # attenuation in the header, no tail, no lights
    assert manifest["headerBytes"] == 64 and manifest["lightsPerRecord"] == 0 and buf["lights"].shape == (count, 0, 7)
    assert manifest["layoutVersion"] == 1 and manifest["pAlphaDegrees"] == [] and manifest["qAlphaDegree"] == -1
    assert all(pad == bytes(len(pad)) for pad in buf["padding"])
    for k, record in enumerate(manifest["records"]):
        want = stage_coefficients(probes[record["prim"]])
        got = buf["coefficients"][k]
        if dtype == "float32":
            assert np.array_equal(got, want), record["prim"]  # bit-exact
        else:  # round to nearest half: within half a unit in the last place
            assert np.array_equal(got, want.astype(np.float16).astype(np.float64))
            assert np.all(np.abs(got - want) <= 2.0**-11 * np.abs(want) + 2.0**-25)
        assert np.allclose(buf["position"][k], record["position"], atol=1e-6)
        assert buf["radius"][k] == np.float32(record["influenceRadius"])


def test_manifest_orders_records_and_maps_the_grid(scene, tmp_path):
    _, manifest, buf, probes = exported(scene, tmp_path, "float16")
    records = manifest["records"]
    assert [r["prim"] for r in records[:2]] == list(AUTHORED) and manifest["authored"] == {"first": 0, "count": 2}
    assert (manifest["metersPerUnit"], manifest["upAxis"], manifest["colorSpace"]) == (0.01, "Y", "lin_rec709_scene")
    # influence: authored when given, else the distance to the nearest other authored probe
    a, b = (np.asarray(AUTHORED[p][0]) for p in AUTHORED)
    assert records[0]["influenceRadius"] == 2.5 and records[0]["influenceSource"] == "authored"
    assert records[1]["influenceRadius"] == pytest.approx(np.linalg.norm(a - b), rel=1e-12)
    origin, spacing, dims = volume_grid()
    (vol,) = manifest["volumes"]
    assert vol["prim"] == "/World/Volume" and vol["dims"] == list(dims) == [3, 2, 2]
    assert np.allclose(vol["origin"], origin) and np.allclose(vol["spacing"], spacing) and vol["cellOffset"] == 0
    for cell in np.ndindex(*dims):
        index = vol["cells"][(cell[0] * dims[1] + cell[1]) * dims[2] + cell[2]]
        if cell == EMPTY_CELL:
            assert index == -1
            continue
        record = records[index]
        assert record["prim"] == f"/World/Volume/probe_{'_'.join(f'{c:02d}' for c in cell)}" and record["cell"] == list(cell)
        assert np.allclose(buf["position"][index], origin + np.asarray(cell) * spacing, atol=1e-5)
        assert record["influenceRadius"] == pytest.approx(np.linalg.norm(spacing))
    assert sorted(i for i in vol["cells"] if i >= 0) == list(range(2, len(probes)))


def test_dfg_files_hold_the_table_the_reconstruction_uses(scene, tmp_path):
    exported(scene, tmp_path, "float16")
    table = dfg_table()
    size = table.size
    raw = np.frombuffer((tmp_path / "float16" / "dfg.f32").read_bytes(), dtype="<f4").reshape(size, size, 2)
    # row j = sqrt(alpha) node j, column i = n.v node i
    assert np.array_equal(raw[..., 0], (table.s - table.b).T.astype(np.float32))
    assert np.array_equal(raw[..., 1], table.b.T.astype(np.float32))
    # a published value (method.md): n.v = 0.5, perceptual roughness 0.5 -> A 0.83492, B 0.02235;
    # nodes: n.v = 0.5 lies between columns 31 and 32, read it through the numpy lookup instead
    a, b = table.scale_bias(0.5, 0.25)
    assert (float(a), float(b)) == pytest.approx((0.83492, 0.02235), abs=2e-3)
    image = oiio.ImageBuf(str(tmp_path / "float16" / "dfg.exr"))
    assert image.spec().channelnames == ("R", "G") and image.spec().format == oiio.FLOAT
    assert np.array_equal(image.get_pixels(oiio.FLOAT), raw)
    # the exported decoder is the generic one specialised to this buffer's model (its constants first)
    layout = unpack_records((tmp_path / "float16" / "probes.shexp").read_bytes()).layout
    shader = (tmp_path / "float16" / "shexp.glsl").read_text()
    lights = unpack_records((tmp_path / "float16" / "probes.shexp").read_bytes()).lights
    point = bool(np.any((lights[..., 6] == 0) & np.any(lights[..., :3] != 0, axis=-1)))
    assert shader == specialised_shader(layout, point) and SHADER_PATH.read_text() in shader
    assert f"#define SHEXP_FIXED_LP {layout.p_degree}\n" in shader and "#define SHEXP_FIXED_SCALAR 2u\n" in shader


def test_export_is_deterministic_and_replaces_an_earlier_export(scene, tmp_path):
    path, _ = scene
    out = tmp_path / "bundle"
    export_stage(path, str(out), dtype="float32")
    files = FILES[:-1] + ["volume_0.rgba32f"]
    first = {n: (out / n).read_bytes() for n in files}
    export_stage(path, str(out), dtype="float32")
    assert sorted(os.listdir(out)) == files and {n: (out / n).read_bytes() for n in files} == first
    assert sorted(os.listdir(tmp_path)) == ["bundle"]  # no temporary folder left behind


def test_cli_summary_and_bytes_per_probe(scene, tmp_path, capsys):
    path, probes = scene
    assert main(["export", path, "-o", str(tmp_path / "a"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["files"] == FILES and summary["probes"] == len(probes) and summary["authored"] == 2
    assert summary["dtype"] == "float16" and summary["record_stride"] == 224
    assert summary["volumes"] == [{"prim": "/World/Volume", "dims": [3, 2, 2], "probes": 11, "texture": "volume_0.rgba16f"}]
    assert main(["export", path, "-o", str(tmp_path / "b"), "--dtype", "float32"]) == 0
    assert "416 bytes per probe" in capsys.readouterr().out


def test_a_lone_probe_covers_the_stage(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "lone.usda"))
    cube = UsdGeom.Cube.Define(stage, "/Box")
    cube.CreateSizeAttr(2.0)  # bounds (-1, -1, -1) .. (1, 1, 1)
    xf = UsdGeom.Xform.Define(stage, "/Probe")
    xf.AddTranslateOp().Set(Gf.Vec3d(0.5, 0.0, 0.0))
    probe = random_probe(np.random.default_rng(0))
    probe.extra["influence_radius"] = 0.0  # authored, but the schema's "renderer's choice"
    write_probe(probe, xf.GetPrim())
    stage.GetRootLayer().Save()
    export_stage(str(tmp_path / "lone.usda"), str(tmp_path / "out"))
    (record,) = json.loads((tmp_path / "out" / "probes.json").read_text())["records"]
    assert record["influenceSource"] == "stageBounds"
    assert record["influenceRadius"] == pytest.approx(np.sqrt(1.5**2 + 1 + 1))  # to the corner (-1, +-1, +-1)


def test_tail_and_attenuation_are_carried(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "tail.usda"))
    xf = UsdGeom.Xform.Define(stage, "/Probe")
    probe = random_probe(np.random.default_rng(4), t_degree=2, attenuation=(0.25, 0.1, 0.375))
    write_probe(probe, xf.GetPrim())
    stage.GetRootLayer().Save()
    if not read_probe(xf.GetPrim()).bit_equal(probe):
        pytest.skip("probe_io does not store the attenuation / tail block yet")
    export_stage(str(tmp_path / "tail.usda"), str(tmp_path / "out"), dtype="float32")
    buf = read_buffer((tmp_path / "out" / "probes.shexp").read_bytes())
    assert buf["flags"] == 3 and buf["t_degree"] == 2 and buf["attenuation"] == (0.25, np.float32(0.1), 0.375)
    assert buf["stride"] == -(-(16 + 4 * 3 * (25 + 8 + 9)) // 16) * 16
    assert np.array_equal(buf["coefficients"][0], stage_coefficients(probe))


# -- bad input: one clear line, exit 2, nothing written ------------------------------------
def run_cli(capsys, *args) -> tuple[int, str]:
    code = main(["export", *map(str, args)])
    err = capsys.readouterr().err.strip()
    return code, err


def test_stage_without_baked_probes(tmp_path, capsys):
    stage = Usd.Stage.CreateNew(str(tmp_path / "none.usda"))
    UsdGeom.Xform.Define(stage, "/World")
    stage.GetRootLayer().Save()
    code, err = run_cli(capsys, tmp_path / "none.usda", "-o", tmp_path / "out")
    assert code == 2 and "\n" not in err and "no baked probes" in err and "none.usda" in err
    stage.GetPrimAtPath("/World").ApplyAPI("ShExpLightProbeAPI")  # a probe, never baked
    stage.GetRootLayer().Save()
    code, err = run_cli(capsys, tmp_path / "none.usda", "-o", tmp_path / "out")
    assert code == 2 and "\n" not in err and "no baked probes" in err and "</World>.shexp:p" in err
    assert not (tmp_path / "out").exists() and sorted(os.listdir(tmp_path)) == ["none.usda"]


def test_unbaked_probes_mixed_with_baked_ones(scene, tmp_path, capsys):
    path, probes = scene
    stage = Usd.Stage.Open(path)
    stage.GetRootLayer().Export(str(tmp_path / "mixed.usda"))
    stage = Usd.Stage.Open(str(tmp_path / "mixed.usda"))
    UsdGeom.Xform.Define(stage, "/World/Unbaked").GetPrim().ApplyAPI("ShExpLightProbeAPI")
    stage.GetRootLayer().Save()
    code, err = run_cli(capsys, tmp_path / "mixed.usda", "-o", tmp_path / "out")
    assert code == 2 and "\n" not in err
    assert f"1 of {len(probes) + 1} probes are not baked" in err and "</World/Unbaked>" in err
    assert sorted(os.listdir(tmp_path)) == ["mixed.usda"]


def test_unwritable_output_leaves_nothing(scene, tmp_path, capsys):
    path, _ = scene
    (tmp_path / "a_file").write_text("not a folder")
    for target in (tmp_path / "a_file", tmp_path / "a_file" / "bundle"):
        code, err = run_cli(capsys, path, "-o", target)
        assert code == 2 and "\n" not in err and str(tmp_path / "a_file") in err, err
    assert sorted(os.listdir(tmp_path)) == ["a_file"] and (tmp_path / "a_file").read_text() == "not a folder"


def test_a_failed_export_keeps_the_earlier_one(scene, tmp_path, capsys):
    path, _ = scene
    out = tmp_path / "bundle"
    export_stage(path, str(out))
    before = {n: (out / n).read_bytes() for n in FILES}
    (tmp_path / "empty.usda").write_text("#usda 1.0\n")
    code, _ = run_cli(capsys, tmp_path / "empty.usda", "-o", out)
    assert code == 2 and {n: (out / n).read_bytes() for n in sorted(os.listdir(out))} == before


def test_probes_of_different_models_are_refused(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "two.usda"))
    rng = np.random.default_rng(1)
    for name, degree in (("A", 4), ("B", 3)):
        write_probe(random_probe(rng, p_degree=degree), UsdGeom.Xform.Define(stage, f"/{name}").GetPrim())
    stage.GetRootLayer().Save()
    with pytest.raises(ExportError, match="</B> has a different probe model than </A>"):
        export_stage(str(tmp_path / "two.usda"), str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_grid_probes_moved_by_the_bake_keep_their_cell(scene, tmp_path, capsys):
    """The bake may move a grid probe off geometry by a quarter of the spacing: its cell stays."""
    path, _ = scene
    moved = "/World/Volume/probe_00_01_00"
    for shift, ok in ((0.4, True), (0.7, False)):  # spacing 2: the bake moves a probe at most 0.5
        stage = Usd.Stage.Open(path)
        stage.GetRootLayer().Export(str(tmp_path / "moved.usda"))
        stage = Usd.Stage.Open(str(tmp_path / "moved.usda"))
        op = UsdGeom.Xformable(stage.GetPrimAtPath(moved)).GetOrderedXformOps()[0]
        op.Set(op.Get() + Gf.Vec3d(shift / 4.0, 0, 0))  # local units: the volume is scaled by 4 in x
        stage.GetRootLayer().Save()
        code, err = run_cli(capsys, tmp_path / "moved.usda", "-o", tmp_path / f"out{shift}")
        if ok:
            manifest = json.loads((tmp_path / f"out{shift}" / "probes.json").read_text())
            record = next(r for r in manifest["records"] if r["prim"] == moved)
            origin, spacing, _ = volume_grid()
            assert code == 0 and record["cell"] == [0, 1, 0]
            assert np.allclose(record["position"], origin + [shift, spacing[1], 0])
        else:
            assert code == 2 and "\n" not in err and f"<{moved}>" in err and "(0, 1, 0)" in err
            assert not (tmp_path / f"out{shift}").exists()


# -- probe lights: version 2, a 96-byte header, disc light rows after the coefficients --------
def lit_probes(rng, t_degree: int) -> list:
    """Four probes with 0, 1, 3 and 2 disc lights: a sun beyond float16's range, a power float16 would flush."""
    probes = [random_probe(rng, t_degree=t_degree, attenuation=(0.25, 0.1, 0.0), lights=k, angle=(0.0, 14.0))
              for k in (0, 1, 3, 2)]
    probes[2].lights[0, 3:6] = (9e4, 1.5e5, 7e4)
    probes[3].lights[1, 3:6] = (1e-30, 0.0, 3e-8)
    probes[3].lights[0, 6] = 0.0  # a point light among the discs
    return probes


@pytest.mark.parametrize("dtype, t_degree, light_offset, stride", [
    ("float32", 2, 16 + 4 * 3 * 42, 608),   # 42 triplets: lights at 520, 520 + 3 * 28 = 604 -> 608
    ("float16", 2, 16 + 2 * 3 * 42, 336),   # 268 + 3 * 20 = 328 -> 336
    ("float16", -1, 216, 288),              # 33 triplets: 16 + 198 = 214, aligned up to 216; + 60 -> 288
])
def test_probe_lights_round_trip(dtype, t_degree, light_offset, stride):
    rng = np.random.default_rng(8)
    probes = lit_probes(rng, t_degree)
    positions, radii = rng.normal(size=(4, 3)), rng.uniform(1.0, 3.0, 4)
    lights = light_rows(probes)
    assert lights.shape == (4, 3, 7) and lights.dtype == np.float32
    layout = layout_of(probes[0], dtype, lights.shape[1])
    data = pack_records(layout, positions, radii, np.stack([probe_coefficients(p) for p in probes]), lights)
    buf = read_buffer(data)  # the independent reader
    assert (buf["version"], buf["offset"], buf["stride"], buf["size"]) == (2, 96, stride, 96 + 4 * stride)
    assert buf["flags"] == (7 if t_degree >= 0 else 5) and buf["lights_per_record"] == 3
    assert buf["light_offset"] == light_offset and buf["header_pad"] == bytes(12) and data[72:84] == bytes(12)
    assert all(pad == bytes(len(pad)) for pad in buf["padding"])
    for k, probe in enumerate(probes):
        count, stored = len(probe.lights), probe.astype(dtype)  # float16: directions and angles rounded
        assert buf["lights"][k, :count].tobytes() == stored.lights.tobytes()  # powers float32, bit-exact
        assert np.array_equal(buf["lights"][k, :count, 3:6], probe.lights[:, 3:6])
        assert not buf["lights"][k, count:].any()  # padding rows: all zero
        want = stage_coefficients(probe)
        rounded = want if dtype == "float32" else want.astype(np.float16).astype(np.float64)
        assert np.array_equal(buf["coefficients"][k], rounded)
        assert np.array_equal(buf["position"][k], positions[k].astype(np.float32))
        assert stride == -(-(-(-(16 + probe.nbytes(dtype) - count * layout.row_bytes) // 4) * 4
                             + 3 * layout.row_bytes) // 16) * 16  # ShExpProbe.nbytes: the buffer's sizes
    assert buf["lights"][2, 0, 4] == 1.5e5 and buf["lights"][3, 1, 3] == np.float32(1e-30)
    back = unpack_records(data)  # the module's reader
    assert back.layout == layout and back.lights.tobytes() == buf["lights"].tobytes()
    assert np.array_equal(back.coefficients, buf["coefficients"]) and np.array_equal(back.radii, buf["radius"])
    assert all(back.probe(k).bit_equal(p.astype(dtype)) for k, p in enumerate(probes))


def alpha_probes(rng, lights=(2, 0, 1)) -> list:
    """Probes with alpha terms (P orders of degree 2 and 1, Q' degree 1), a tail and disc lights."""
    return [random_probe(rng, t_degree=2, attenuation=(0.25, 0.1, 0.4), scale=0.1, lights=k, angle=(2.0, 12.0),
                         p_alpha_degrees=(2, 1), q_alpha_degree=1) for k in lights]


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_alpha_terms_round_trip(dtype):
    rng = np.random.default_rng(12)
    probes = alpha_probes(rng)
    positions, radii = rng.normal(size=(3, 3)), rng.uniform(1.0, 3.0, 3)
    data = pack_probes(probes, positions, radii, dtype)
    size = np.dtype(dtype).itemsize
    triplets = 25 + 8 + 9 + 9 + 4 + 3  # P, Q, t, P alpha orders 1 (degree 2) and 2 (degree 1), Q' (degree 1)
    light_offset = -(-(16 + 3 * size * triplets) // 4) * 4
    stride = -(-(light_offset + 2 * {4: 28, 2: 20}[size]) // 16) * 16
    # the version-2 header from docs/engine.md's table, with struct alone
    want = struct.pack("<8s7I2fI3fI5I12x", b"SHEXPRB\0", 2, 3, 4, 2, {4: 1, 2: 2}[size], stride, 96, 0.25, 1.0,
                       1 | 2 | 4 | 8, 0.25, np.float32(0.1), 0.4, 2, 2, light_offset, 3, 2, 1)
    assert data[:96] == want and len(data) == 96 + 3 * stride
    buf = read_buffer(data)
    assert (buf["p_alpha_degrees"], buf["q_alpha_degree"]) == ((2, 1), 1) and buf["light_offset"] == light_offset
    assert all(pad == bytes(len(pad)) for pad in buf["padding"])
    back = unpack_records(data)
    for k, probe in enumerate(probes):
        stored = probe.astype(dtype)
        assert np.array_equal(buf["coefficients"][k], np.concatenate([stored.p, stored.q, stored.t, stored.p_alpha,
                                                                     stored.q_alpha]))  # P alpha: order 1, then 2
        assert buf["lights"][k, :len(probe.lights)].tobytes() == stored.lights.tobytes()
        assert back.probe(k).bit_equal(stored)
    one = [random_probe(rng, scale=0.1, p_alpha_degrees=(3,)) for _ in range(2)]  # one P order, no Q': zeros after
    data = pack_probes(one, np.zeros((2, 3)), np.ones(2), dtype)
    assert struct.unpack_from("<I", data, 44)[0] == 1 | 8 and struct.unpack_from("<5I", data, 64) == (0, 0, 4, 0, 0)
    assert unpack_records(data).probe(1).bit_equal(one[1].astype(dtype))


def test_p_lobe_is_carried_in_the_version_2_header():
    """P's lobe alone makes a version-2 buffer: flag bit 4, float16 (kappa, e, beta, f) at bytes 84-91."""
    rng = np.random.default_rng(15)
    probes = [random_probe(rng, t_degree=1, attenuation=(0.3, 0.1, 0.0), scale=0.1, p_lobe=(0.5, 1.5, 0.3, 2.0)) for _ in range(2)]
    data = pack_probes(probes, np.zeros((2, 3)), np.ones(2), "float16")
    assert struct.unpack_from("<2I", data, 8) == (2, 2) and struct.unpack_from("<I", data, 32)[0] == 96
    assert struct.unpack_from("<I", data, 44)[0] == 1 | 2 | 16
    assert struct.unpack_from("<4e", data, 84) == (0.5, 1.5, float(np.float16(0.3)), 2.0) and data[92:96] == bytes(4)
    back = unpack_records(data)
    assert back.layout.p_lobe == probes[1].p_lobe and back.probe(1).bit_equal(probes[1].astype("float16"))
    plain = [dataclasses.replace(p, p_lobe=(0.0, 1.0, 0.0, 1.0)) for p in probes]  # no lobe: version 1
    data = pack_probes(plain, np.zeros((2, 3)), np.ones(2), "float16")
    assert struct.unpack_from("<I", data, 8)[0] == 1 and unpack_records(data).layout.p_lobe == (0.0, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="ProbeB has a different probe model than ProbeA"):
        pack_probes([probes[0], plain[1]], np.zeros((2, 3)), np.ones(2), names=["ProbeA", "ProbeB"])


def test_alpha_term_and_version_errors():
    rng = np.random.default_rng(14)
    three = random_probe(rng, scale=0.1, p_alpha_degrees=(1, 1, 0))
    with pytest.raises(ValueError, match="at most 2 P alpha-term orders"):
        pack_probes([three], np.zeros((1, 3)), np.ones(1))
    mixed = alpha_probes(rng, (0, 0)) + [random_probe(rng, t_degree=2, attenuation=(0.25, 0.1, 0.4), scale=0.1,
                                                      p_alpha_degrees=(2,), q_alpha_degree=1)]
    with pytest.raises(ValueError, match="ProbeC has a different probe model than ProbeA"):
        pack_probes(mixed, np.zeros((3, 3)), np.ones(3), names=["ProbeA", "ProbeB", "ProbeC"])
    with pytest.raises(ValueError, match="alpha terms need version 2"):
        BufferLayout(4, 2, -1, (0.25, 1.0), (0.5, 0.5, 0.5), p_alpha_degrees=(1,), version=1)
    data = bytearray(pack_probes(alpha_probes(rng, (1,)), np.zeros((1, 3)), np.ones(1)))
    with pytest.raises(ValueError, match="truncated"):
        unpack_records(bytes(data[:-4]))
    data[8:12] = struct.pack("<I", 3)  # version 3 without its shared-lights flag
    with pytest.raises(ValueError, match="disagree with the version-3 header"):
        unpack_records(bytes(data))
    data[8:12] = struct.pack("<I", 4)
    with pytest.raises(ValueError, match="version 4"):
        unpack_records(bytes(data))


def test_version_1_light_buffers_still_read():
    """A buffer of the older light layout (version 1, 80-byte header, 6-float32 rows [d, P]) reads as point lights."""
    rng = np.random.default_rng(15)
    probes = [random_probe(rng, lights=k) for k in (2, 1)]  # point lights: angle 0
    positions, radii = rng.normal(size=(2, 3)), np.array([1.5, 2.0])
    stride = -(-(216 + 2 * 24) // 16) * 16  # float16: lights at 216, two rows of 24 bytes -> 272
    want = struct.pack("<8s7I2fI3fI2I8x", b"SHEXPRB\0", 1, 2, 4, 2, 2, stride, 80, 0.25, 1.0, 1 | 4, 0.5, 0.5, 0.5, 0,
                       2, 216)
    for k, probe in enumerate(probes):
        record = struct.pack("<4f", *positions[k], radii[k]) + struct.pack("<99e", *stage_coefficients(probe).ravel())
        record += bytes(216 - len(record)) + np.asarray(probe.lights[:, :6], "<f4").tobytes()
        want += record + bytes(stride - len(record))
    back = unpack_records(want)
    assert (back.layout.version, back.layout.lights, back.lights.shape) == (1, 2, (2, 2, 7))
    # float16 coefficients, the lights float32 as they were
    assert all(back.probe(k).bit_equal(dataclasses.replace(p.astype("float16"), lights=p.lights))
               for k, p in enumerate(probes))
    assert read_buffer(want)["lights"].tobytes() == back.lights.tobytes()
    # the writer still makes that layout when asked for version 1 (the shader test decodes it)
    layout = BufferLayout(4, 2, -1, (0.25, 1.0), (0.5, 0.5, 0.5), "float16", 2, version=1)
    assert pack_records(layout, positions, radii, np.stack([probe_coefficients(p) for p in probes]),
                        light_rows(probes)) == want


def test_without_lights_the_layout_is_the_old_one_byte_for_byte():
    rng = np.random.default_rng(9)
    probes = [random_probe(rng) for _ in range(2)]
    lights = light_rows(probes)
    layout = layout_of(probes[0], "float16", lights.shape[1])
    positions, radii = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 0.25]]), np.array([2.5, 7.0])
    data = pack_records(layout, positions, radii, np.stack([probe_coefficients(p) for p in probes]), lights)
    # the version-1 layout from docs/engine.md's table, with struct alone
    want = struct.pack("<8s7I2fI3fI", b"SHEXPRB\0", 1, 2, 4, 2, 2, 224, 64, 0.25, 1.0, 1, 0.5, 0.5, 0.5, 0)
    for k, probe in enumerate(probes):
        record = struct.pack("<4f", *positions[k], radii[k]) + struct.pack("<99e", *stage_coefficients(probe).ravel())
        want += record + bytes(224 - len(record))
    assert data == want
    back = unpack_records(data)
    assert back.layout.lights == 0 and back.lights.shape == (2, 0, 7) and back.layout.version == 1


def test_export_carries_probe_lights(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "lit.usda"))
    rng = np.random.default_rng(10)
    probes = {}
    for name, count, x in (("A", 2, 0.0), ("B", 0, 4.0), ("C", 1, 8.0)):
        xf = UsdGeom.Xform.Define(stage, f"/{name}")
        xf.AddTranslateOp().Set(Gf.Vec3d(x, 0.0, 0.0))
        probes[f"/{name}"] = random_probe(rng, t_degree=2, attenuation=(0.25, 0.1, 0.0), lights=count)
        write_probe(probes[f"/{name}"], xf.GetPrim())
    probes["/A"].lights[0, 3:6] = (2e5, 1e5, 5e4)  # a sun beyond float16: a float16 export still carries it
    write_probe(probes["/A"], stage.GetPrimAtPath("/A"))
    stage.GetRootLayer().Save()
    assert all(read_probe(stage.GetPrimAtPath(p)).bit_equal(probe) for p, probe in probes.items())  # lights read back
    export_stage(str(tmp_path / "lit.usda"), str(tmp_path / "out"), dtype="float16", shared_lights=False)
    manifest = json.loads((tmp_path / "out" / "probes.json").read_text())
    buf = read_buffer((tmp_path / "out" / "probes.shexp").read_bytes())
    assert manifest["headerBytes"] == buf["offset"] == 96 and manifest["lightsPerRecord"] == buf["lights_per_record"] == 2
    assert manifest["layoutVersion"] == buf["version"] == 2
    assert manifest["lightOffset"] == buf["light_offset"] and manifest["recordStride"] == buf["stride"]
    assert [r["lights"] for r in manifest["records"]] == [2, 0, 1]
    for k, record in enumerate(manifest["records"]):
        probe = probes[record["prim"]]
        assert buf["lights"][k, :len(probe.lights)].tobytes() == probe.astype("float16").lights.tobytes()
        assert not buf["lights"][k, len(probe.lights):].any()
    # the default: one shared light table (version 3), read here from the layout of docs/engine.md alone
    export_stage(str(tmp_path / "lit.usda"), str(tmp_path / "v3"), dtype="float16")
    data = (tmp_path / "v3" / "probes.shexp").read_bytes()
    manifest = json.loads((tmp_path / "v3" / "probes.json").read_text())
    version, count, stride, offset = (struct.unpack_from("<I", data, at)[0] for at in (8, 12, 28, 32))
    (flags,) = struct.unpack_from("<I", data, 44)
    rows, light_offset = struct.unpack_from("<2I", data, 64)
    table_offset, sources = struct.unpack_from("<2I", data, 96)
    assert (version, offset, rows, flags & 32) == (3, 112, 2, 32) == (manifest["layoutVersion"], manifest["headerBytes"],
                                                                      manifest["lightsPerRecord"], 32)
    assert sources == 3 and table_offset == offset + count * stride and len(data) == table_offset + 16 * sources
    assert (manifest["lightSources"], manifest["lightTableOffset"]) == (sources, table_offset)
    table = np.frombuffer(data, "<f4", 4 * sources, table_offset).reshape(sources, 4)
    for k, record in enumerate(manifest["records"]):
        probe = probes[record["prim"]]
        block = np.frombuffer(data, "<u4", 4 * rows, offset + k * stride + light_offset).reshape(rows, 4)
        seen = block[block[:, 0] > 0]
        assert len(seen) == len(probe.lights) and np.all(np.diff(seen[:, 0].astype(int)) > 0)
        for row in seen:  # each light of the probe: its direction, angle and power as stored (float32 here)
            light = probe.lights[np.argmax(probe.lights[:, :3] @ table[row[0] - 1, :3])]
            np.testing.assert_array_equal(table[row[0] - 1], np.r_[light[:3], light[6]].astype(np.float32))
            np.testing.assert_array_equal(row[1:].view("<f4"), light[3:6].astype(np.float32))


def test_export_carries_alpha_terms_and_refuses_mixed_degrees(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "alpha.usda"))
    probes = alpha_probes(np.random.default_rng(16), (1, 0))
    for name, probe in zip("AB", probes):
        write_probe(probe, UsdGeom.Xform.Define(stage, f"/{name}").GetPrim())
    stage.GetRootLayer().Save()
    if not read_probe(stage.GetPrimAtPath("/A")).bit_equal(probes[0]):
        pytest.skip("probe_io does not store the alpha terms yet")
    export_stage(str(tmp_path / "alpha.usda"), str(tmp_path / "out"), dtype="float32", shared_lights=False)
    manifest = json.loads((tmp_path / "out" / "probes.json").read_text())
    assert [manifest[k] for k in ("layoutVersion", "headerBytes", "pAlphaDegrees", "qAlphaDegree")] == [2, 96, [2, 1], 1]
    back = unpack_records((tmp_path / "out" / "probes.shexp").read_bytes())  # float32: bit-exact
    assert all(back.probe(k).bit_equal(p) for k, p in enumerate(probes))
    other = random_probe(np.random.default_rng(17), t_degree=2, attenuation=(0.25, 0.1, 0.4), p_alpha_degrees=(1,))
    write_probe(other, UsdGeom.Xform.Define(stage, "/C").GetPrim())
    stage.GetRootLayer().Save()
    with pytest.raises(ExportError, match="</C> has a different probe model than </A>"):
        export_stage(str(tmp_path / "alpha.usda"), str(tmp_path / "out2"))
    assert not (tmp_path / "out2").exists()


def test_a_reexport_replaces_the_volume_texture_of_the_other_dtype(scene, tmp_path):
    path, _ = scene
    out = tmp_path / "bundle"
    export_stage(path, str(out), dtype="float16")
    export_stage(path, str(out), dtype="float32")
    manifest = json.loads((out / "probes.json").read_text())
    assert sorted(os.listdir(out)) == FILES[:-1] + ["volume_0.rgba32f"] == sorted(FILES[:-1] + [manifest["volumes"][0]["texture"]["file"]])
    size = manifest["volumes"][0]["texture"]["size"]
    assert (out / "volume_0.rgba32f").stat().st_size == int(np.prod(size)) * 16
