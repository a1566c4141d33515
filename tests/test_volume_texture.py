"""Volume textures: the sampler blends a volume's 8 corners (issue 23, item 5; docs/engine.md).

:mod:`usd_shexp.export.volume_texture` lays a volume's coefficients (and its
shared lights' powers) out as an RGBA 3D texture, premultiplied by a presence
channel, so one trilinear fetch per slice is the buffer path's renormalised
blend of the present corners.  References: the trilinear blend written out
corner by corner (numpy), and the buffer path (``shexp_blend_add_volume`` +
``shexp_evaluate_blend``, itself checked against ``ShExpProbe.evaluate`` in
test_shader.py) run on Mesa's llvmpipe beside the texture path.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from engine_fixtures import EMPTY_CELL, probe_stage, random_lights
from test_shader import BLEND_MAIN, gl, random_inputs, relative_error, report, run_shader  # noqa: F401  (gl: fixture)
from usd_shexp.export.light_table import share_lights
from usd_shexp.export.probe_buffer import layout_of, pack_records, unpack_records
from usd_shexp.export.shader_source import specialised_shader
from usd_shexp.export.volume_texture import MAX_DEPTH, blend_cells, coefficient_slices, sample, slot_lights, volume_texels
from usd_shexp.usd.export_stage import export_stage

TEXTURE_MAIN = """
layout(std430, binding = 2) readonly buffer Inputs { vec4 inputs[]; };
layout(std430, binding = 3) writeonly buffer Outputs { vec4 outputs[]; };
uniform uint sample_count;
uniform vec3 volume_origin;
uniform vec3 volume_spacing;
uniform ivec3 volume_dims;
uniform int volume_lights;
void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= sample_count) return;
    vec4 a = inputs[4u * i], b = inputs[4u * i + 1u], c = inputs[4u * i + 2u], x = inputs[4u * i + 3u];
    ShexpVolumeTexture vt = ShexpVolumeTexture(volume_origin, volume_spacing, volume_dims, volume_lights);
    outputs[i] = vec4(shexp_evaluate_volume_texture(vt, x.xyz, a.xyz, b.xyz, a.w, c.xyz), 0.0);
}
"""


def corner_blend(dims, cells, values: np.ndarray, g: np.ndarray) -> np.ndarray:
    """The buffer path's blend at cell coordinates ``g``: trilinear weights of the present corners,
    renormalised (shexp_blend_add_volume), of per-record ``values (K, ...)``."""
    dims, values = np.asarray(dims), np.asarray(values, np.float64)
    g = np.clip(g, 0, dims - 1)
    i0 = np.minimum(np.floor(g).astype(int), np.maximum(dims - 2, 0))
    f = g - i0
    total, acc = 0.0, 0.0
    for hi in np.ndindex(2, 2, 2):
        c = np.where(hi, np.minimum(i0 + 1, dims - 1), i0)
        rec = cells[(c[0] * dims[1] + c[1]) * dims[2] + c[2]]
        w = float(np.prod(np.where(hi, f, 1 - f)))
        if rec >= 0:
            total, acc = total + w, acc + w * values[rec]
    return acc / total


def test_texels_are_the_renormalised_blend_of_the_present_corners():
    rng = np.random.default_rng(5)
    dims = (4, 2, 5)
    cells = np.arange(40)
    cells[[5, 17, 33]] = -1  # empty cells: their corners drop out of the blend
    records = 50  # more records than cells: the volume names a subset, out of order
    cells = np.where(cells >= 0, rng.permutation(records)[:40], -1)
    coefficients = rng.normal(size=(records, 65, 3)).astype(np.float32)
    lights = np.zeros((records, 3, 7), np.float32)
    for k in range(records):  # 0 to 3 lights each, all different: many sources, few per cell
        lights[k, :k % 4] = random_lights(rng, k % 4, angle=(1.0, 12.0))
    table = share_lights(lights)
    vt = volume_texels(dims, cells, coefficients, table)
    slices = coefficient_slices(65)
    assert slices == 49 and vt.slices == slices and vt.size == (4, 2, (5 + 2) * (slices + 3 * vt.slots))
    assert set(vt.sources) == {int(s) for s in table.index[cells[cells >= 0]].ravel() if s >= 0}
    # the slots are reused across the volume: fewer than its sources, at least the most a blend cell sees
    grid = cells.reshape(dims)
    most = max(len({int(s) for c in corners if grid[c] >= 0 for s in table.index[grid[c]] if s >= 0})
               for _, corners in blend_cells(dims))
    assert most <= vt.slots < len(vt.sources)
    g = rng.uniform(-0.5, np.asarray(dims) - 0.5, (300, 3))
    g[:40] = np.clip(g[:40], 0, np.asarray(dims) - 1).round()  # grid points and the clamped border
    fetched = sample(vt, dims, g)
    present = fetched[:, 48, 3]  # value 3 T = 195: slice 48, component 3
    assert np.all(present >= 0) and np.all(present <= 1 + 1e-12)
    empty = present == 0  # all the weight on empty cells: nothing to blend (the shader returns 0, as the buffer)
    assert 0 < empty.sum() < 10
    g, fetched, present = g[~empty], fetched[~empty], present[~empty]
    blended = fetched[:, :slices].reshape(len(g), -1)[:, :195] / present[:, None]
    rows = slot_lights(vt, dims, g)  # (N, K, 4) the cell's source [d, angle] in each slot, 0 unused
    # which light-table source each slot holds: its row, exactly (float32 texels), -1 for an all-zero row
    match = np.all(rows[:, :, None, :] == table.sources[None, None], axis=-1)  # (N, K, S)
    assert np.all(match.sum(-1) == np.any(rows != 0, axis=-1))
    held = np.where(match.any(-1), match.argmax(-1), -1)
    power_of = {int(s): np.where((table.index == s)[..., None], table.power, 0).sum(1) for s in vt.sources}
    for p in range(len(g)):
        np.testing.assert_allclose(blended[p], corner_blend(dims, cells, coefficients.reshape(records, -1), g[p]),
                                   rtol=1e-9, atol=1e-9)
        # every source a corner of the cell sees sits in exactly one slot, its blended power there
        want = {s: corner_blend(dims, cells, power_of[s], g[p]) for s in vt.sources}
        cell_sources = {s for s, w in want.items() if np.any(w > 0)}
        assert cell_sources <= {int(s) for s in held[p] if s >= 0} and len(set(held[p][held[p] >= 0])) == np.sum(held[p] >= 0)
        for m in range(vt.slots):
            got = fetched[p, slices + m, :3] / present[p]
            np.testing.assert_allclose(got, want[int(held[p, m])] if held[p, m] >= 0 else 0.0, rtol=1e-9, atol=1e-9)


def test_a_texture_deeper_than_gl_allows_is_refused():
    coefficients = np.zeros((1, 65, 3), np.float32)
    nz = MAX_DEPTH // 49 - 1  # nz + 2 layers a slice (the guard layers) x 49 slices: just over the limit
    with pytest.raises(ValueError, match=f"depth {nz + 2} layers x 49 slices"):
        volume_texels((1, 1, nz), [0] + [-1] * (nz - 1), coefficients)


@pytest.mark.parametrize("with_lights, dtype, faces", [(False, "float32", False), (True, "float32", False),
                                                        (True, "float16", False), (True, "float32", True)])
def test_texture_path_matches_the_buffer_path_on_llvmpipe(gl, tmp_path, with_lights, dtype, faces):
    """The same points of a volume with an empty cell, shaded through the texture and through the buffer.

    float16: an RGBA16F texture (what a float16 export writes) beside a float16 buffer, the same rounded
    coefficients; what differs is the texture's float16 light powers (its sources are split hi + lo) against
    the buffer's float32 rows.  faces: every probe the same (coefficients and lights), the points beyond the
    grid's z faces, so the blend is that probe wherever the weights fall and any mixing of a neighbouring
    slice (the guard layers' job: the coordinate's rounding there) shows as an error: 1.3e-5 at most with
    them, 1.5e-3 without."""
    import moderngl

    kwargs = dict(q_degree=3, t_degree=2, attenuation=(0.3, 0.1, 0.0), p_alpha_degrees=(2, 1), q_alpha_degree=1)
    probes = probe_stage(str(tmp_path / "scene.usda"), seed=4, **kwargs)
    export_stage(str(tmp_path / "scene.usda"), str(tmp_path / "out"), dtype="float32")
    manifest = json.loads((tmp_path / "out" / "probes.json").read_text())
    stored = unpack_records((tmp_path / "out" / "probes.shexp").read_bytes())
    coefficients, count = stored.coefficients, len(stored.coefficients)
    template = next(iter(probes.values()))
    table = None
    if with_lights:
        rng = np.random.default_rng(9)
        rows = np.zeros((count, 3, 7), np.float32)
        sun = random_lights(rng, 1, angle=(6.0, 6.0))[0]
        for k in range(count):  # the sun in every probe, with its own power, and 0 to 2 lights of its own
            rows[k, 0] = np.r_[sun[:3], sun[3:6] * rng.uniform(0.5, 2.0), sun[6]]
            rows[k, 1:1 + k % 3] = random_lights(rng, k % 3, angle=(0.0, 12.0))
        if faces:
            rows[:], coefficients = rows[0], np.broadcast_to(coefficients[:1], coefficients.shape).copy()
        table = share_lights(rows)
    layout = layout_of(template, dtype, table.slots if table else 0, shared=table is not None)
    buffer = pack_records(layout, stored.positions, stored.radii, coefficients, table if table else np.zeros((count, 0, 7)))
    vol = manifest["volumes"][0]
    cells = vol["cells"]
    assert cells[(EMPTY_CELL[0] * vol["dims"][1] + EMPTY_CELL[1]) * vol["dims"][2] + EMPTY_CELL[2]] == -1
    vt = volume_texels(vol["dims"], cells, coefficients, table)
    if not with_lights:  # the exported texture is this one, byte for byte
        written = np.frombuffer((tmp_path / "out" / vol["texture"]["file"]).read_bytes(), "<f4")
        np.testing.assert_array_equal(written, vt.texels.ravel())
        assert vol["texture"]["size"] == list(vt.size) and vol["texture"]["format"] == "RGBA32F"
    texel_type = "<f2" if dtype == "float16" else "<f4"
    texture = gl.texture3d(vt.size, 4, np.ascontiguousarray(vt.texels, texel_type).tobytes(), dtype=texel_type[1:])
    texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
    texture.repeat_x = texture.repeat_y = texture.repeat_z = False
    texture.use(location=1)
    rng = np.random.default_rng(21)
    samples = 512
    lo = np.asarray(vol["origin"])
    hi = lo + np.asarray(vol["spacing"]) * (np.asarray(vol["dims"]) - 1)
    x = rng.uniform(lo - 0.3, hi + 0.3, (samples, 3))  # the grid and around it (clamped)
    if faces:  # beyond the z faces: g_z clamped to the first or the last layer
        x[:, 2] = np.where(np.arange(samples) % 2 == 0, lo[2] - rng.uniform(0.01, 1.0, samples),
                           hi[2] + rng.uniform(0.01, 1.0, samples))
    n, v, alpha, f0 = random_inputs(rng, samples, (0.2, 1.0))
    inputs = np.stack([np.c_[n, alpha], np.c_[v, np.zeros(samples)], np.c_[f0, np.zeros(samples)],
                       np.c_[x, np.zeros(samples)]], axis=1).reshape(-1, 4)
    decoder = specialised_shader(layout, point_lights=True)
    uniforms = {"volume_origin": tuple(vol["origin"]), "volume_spacing": tuple(vol["spacing"]),
                "volume_dims": tuple(vol["dims"])}
    want = run_shader(gl, BLEND_MAIN, buffer, inputs, samples, cells=cells, uniforms={**uniforms, "authored_count": 0},
                      decoder=decoder)
    got = run_shader(gl, TEXTURE_MAIN, buffer, inputs, samples, cells=cells,
                     uniforms={**uniforms, "volume_lights": vt.slots}, decoder=decoder)
    texture.release()
    err = relative_error(got, want)
    report(f"volume texture vs buffer blend{', with lights' if with_lights else ''}, {dtype}"
           f"{', one probe, beyond the z faces' if faces else ''}", err)
    assert np.all(np.isfinite(got)) and err.max() < (5e-5 if faces else 2e-4 if dtype == "float32" else 2e-3)
    if with_lights and not faces:  # the sun and each probe's own lights: more sources than slots
        assert 2 <= vt.slots < len(vt.sources)
