"""The reference GLSL decoder (usd_shexp/shaders/shexp.glsl) on a real GPU driver.

Mesa's software rasteriser (llvmpipe) through moderngl, headless EGL, GL 4.3
compute shaders.  The shader reads the exported files as an engine would
(probes.shexp as an SSBO, dfg.f32 as an RG32F texture, the manifest's cells
as an int SSBO) and is compared with ``ShExpProbe.evaluate``, the numpy
reference, at 4,096 random (n, v, alpha, F0) per probe, and for probes with
probe lights at views built around each light (its mirror peak, grazing
views, the light below the horizon and grazing it).  A missing GL context is
a failure, never a skip.

Budgets (docs/engine.md): float32 records match within 1e-3 relative; float16
records match the float16-rounded probe within 1e-3 and, for probes without
lights (float16 rounds the lights' directions too), the float32 probe within
the worst case of the rounding (:func:`float16_budget`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest

from usd_shexp.plugins import register_plugins

register_plugins()

from engine_fixtures import AUTHORED, probe_stage, random_lights, random_probe, read_buffer  # noqa: E402
from usd_shexp.export import SHADER_PATH  # noqa: E402
from usd_shexp.export.dfg_files import dfg_texels  # noqa: E402
from usd_shexp.export.probe_buffer import (  # noqa: E402
    BufferLayout,
    layout_of,
    light_rows,
    pack_probes,
    pack_records,
    unpack_records,
)
from usd_shexp.export.probe_buffer import probe_coefficients  # noqa: E402
from usd_shexp.model.probe import ShExpProbe  # noqa: E402
from usd_shexp.model.probe_lights import light_terms  # noqa: E402
from usd_shexp.qa.protocol import MATERIALS  # noqa: E402
from usd_shexp.model.sampling import tangent_frames  # noqa: E402
from usd_shexp.usd.export_stage import export_stage  # noqa: E402
from usd_shexp.usd.probe_io import read_probe  # noqa: E402

SAMPLES = 4096
FLOAT32_BUDGET = 1e-3



def float16_budget(probe: ShExpProbe) -> np.ndarray:
    """Worst-case relative error ``(3,)`` of float16 records against the float32 probe (docs/engine.md).

    Rounding moves each coefficient by at most ``2^-11 |c| + 2^-25`` (the
    second term for subnormals) and ``|g_l Y_i| <= sqrt((2l+1)/(4 pi))``, so
    ``|delta log| <= beta = sum_i sqrt((2l+1)/(4 pi)) (2^-11 |c_i| + 2^-25)``
    over P, Q, t and the alpha terms (``|phi| <= 1``), and E (a positive
    combination of PQ and PQ T) is off by at most ``expm1(beta)``; 1e-5 more
    for float32 arithmetic.  (The lights' float16 directions are not in it:
    compare probes with lights against the rounded probe.)
    """
    beta = np.zeros(3)
    blocks = [(probe.p, 0), (probe.q, 1), (probe.p_alpha, 0), (probe.q_alpha, 1)]
    blocks += [(probe.t, 0)] if probe.t_degree >= 0 else []
    if len(probe.p_alpha):  # order k's block restarts at SH index 0
        blocks[2:3] = [(b, 0) for b in np.split(probe.p_alpha, np.cumsum([(d + 1) ** 2 for d in probe.p_alpha_degrees])[:-1])]
    for block, first in blocks:
        band = np.floor(np.sqrt(np.arange(len(block)) + first))
        beta += (np.sqrt((2 * band + 1) / (4 * np.pi))[:, None] * (2.0**-11 * np.abs(block) + 2.0**-25)).sum(axis=0)
    return np.expm1(beta) + 1e-5
REPO = Path(__file__).resolve().parent.parent

EVALUATE_MAIN = """
layout(std430, binding = 2) readonly buffer Inputs { vec4 inputs[]; };
layout(std430, binding = 3) writeonly buffer Outputs { vec4 outputs[]; };
uniform uint sample_count;
void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= sample_count) return;
    vec4 a = inputs[3u * i], b = inputs[3u * i + 1u], c = inputs[3u * i + 2u];
    outputs[i] = vec4(shexp_evaluate(floatBitsToUint(c.w), a.xyz, b.xyz, a.w, c.xyz), 0.0);
}
"""

BLEND_MAIN = """
layout(std430, binding = 2) readonly buffer Inputs { vec4 inputs[]; };
layout(std430, binding = 3) writeonly buffer Outputs { vec4 outputs[]; };
uniform uint sample_count;
uniform uint authored_count;
uniform vec3 volume_origin;
uniform vec3 volume_spacing;
uniform ivec3 volume_dims;
void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= sample_count) return;
    vec4 a = inputs[4u * i], b = inputs[4u * i + 1u], c = inputs[4u * i + 2u], x = inputs[4u * i + 3u];
    ShexpVolume vol = ShexpVolume(volume_origin, volume_spacing, volume_dims, 0);
    ShexpBlend blend = shexp_blend_at(x.xyz, 0u, authored_count, vol, true);
    outputs[i] = vec4(shexp_evaluate_blend(blend, a.xyz, b.xyz, a.w, c.xyz), 0.0);
}
"""


@pytest.fixture(scope="module")
def gl():
    import moderngl

    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=430)
    except Exception as exc:  # noqa: BLE001 - any failure to get a context fails the test loudly
        pytest.fail(f"cannot create a headless EGL OpenGL 4.3 context ({exc}); the shader tests need "
                    "Mesa's EGL and llvmpipe (apt: libegl1 libgl1-mesa-dri)", pytrace=False)
    yield ctx
    ctx.release()


def run_shader(ctx, main: str, buffer: bytes, inputs: np.ndarray, count: int, cells=(-1,), uniforms=None,
               decoder: str | None = None) -> np.ndarray:
    """Run ``decoder`` (default: the generic ``shexp.glsl``) + ``main`` over ``count`` samples; ``(count, 3)`` float64."""
    import moderngl

    decoder = SHADER_PATH.read_text() if decoder is None else decoder
    source = "#version 430\nlayout(local_size_x = 64) in;\n" + decoder + main
    shader = ctx.compute_shader(source)
    texels = dfg_texels()
    size = texels.shape[0]
    dfg = ctx.texture((size, size), 2, texels.astype("<f4").tobytes(), dtype="f4")
    dfg.filter = (moderngl.NEAREST, moderngl.NEAREST)
    dfg.use(location=0)
    probes = ctx.buffer(buffer)
    cell_buffer = ctx.buffer(np.asarray(cells, dtype="<i4").tobytes())
    inp = ctx.buffer(np.ascontiguousarray(inputs, dtype="<f4").tobytes())
    out = ctx.buffer(reserve=16 * count)
    for binding, buf in enumerate((probes, cell_buffer, inp, out)):
        buf.bind_to_storage_buffer(binding)
    shader["sample_count"].value = count
    for name, value in (uniforms or {}).items():
        shader[name].value = value
    shader.run(group_x=(count + 63) // 64)
    ctx.finish()
    result = np.frombuffer(out.read(), dtype="<f4").reshape(count, 4)[:, :3].astype(np.float64)
    for obj in (probes, cell_buffer, inp, out, dfg, shader):
        obj.release()
    return result


def random_inputs(rng, count: int, alpha_range) -> tuple[np.ndarray, ...]:
    """Unit n, v with n.v > 0 (grazing included), alpha in the range, RGB F0 in [0.02, 1]."""
    n = rng.standard_normal((count, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.standard_normal((count, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = np.where(np.sum(n * v, axis=1, keepdims=True) < 0, -v, v)
    alpha = rng.uniform(*alpha_range, count)
    f0 = rng.uniform(0.02, 1.0, (count, 3))
    return n, v, alpha, f0


def relative_error(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got - want) / np.abs(want)


def probe_buffer(probes: list[ShExpProbe], dtype: str) -> bytes:
    """The probes packed by the exporter's writer (positions and radii unused here), lights included."""
    return pack_probes(probes, np.zeros((len(probes), 3)), np.ones(len(probes)), dtype)


def sample_sets(probes: list[ShExpProbe], seed: int = 1, samples: int = SAMPLES) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    return [random_inputs(rng, samples, p.alpha_range) for p in probes]


def gpu_evaluate(ctx, buffer: bytes, sets: list[tuple[np.ndarray, ...]], decoder: str | None = None) -> np.ndarray:
    """``shexp_evaluate`` of record k at ``sets[k]``; ``(sum of sizes, 3)``."""
    rows = []
    for k, (n, v, alpha, f0) in enumerate(sets):
        m = len(alpha)
        record = np.full(m, k, dtype="<u4").view("<f4")
        rows.append(np.stack([np.c_[n, alpha], np.c_[v, np.zeros(m)], np.c_[f0, record]], axis=1))
    inputs = np.concatenate(rows).reshape(-1, 4)
    return run_shader(ctx, EVALUATE_MAIN, buffer, inputs, len(inputs) // 3, decoder=decoder)


def numpy_evaluate(probes: list[ShExpProbe], sets) -> np.ndarray:
    return np.concatenate([p.evaluate(*s) for p, s in zip(probes, sets)])


def report(name: str, err: np.ndarray) -> None:
    print(f"{name}: max relative {err.max():.3g}, median {np.median(err):.3g}")


def budgets(probes: list[ShExpProbe], sets, dtype: str) -> np.ndarray:
    """Per-sample relative budget ``(N, 3)``: 1e-3 for float32 records, :func:`float16_budget` else."""
    per_probe = [np.full(3, FLOAT32_BUDGET) if dtype == "float32" else float16_budget(p) for p in probes]
    return np.concatenate([np.broadcast_to(b, (len(s[2]), 3)) for b, s in zip(per_probe, sets)])


def decode(ctx, probes: list[ShExpProbe], dtype: str):
    """``(gpu, sets)``: the shader's E for each probe at its 4,096 random samples."""
    sets = sample_sets(probes)
    return gpu_evaluate(ctx, probe_buffer(probes, dtype), sets), sets


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_records_match_evaluate(gl, dtype):
    rng = np.random.default_rng(5)
    probes = [random_probe(rng) for _ in range(3)]
    got, sets = decode(gl, probes, dtype)
    err = relative_error(got, numpy_evaluate(probes, sets))
    report(f"{dtype} records vs the float32 probe", err)
    assert np.all(np.isfinite(got)) and np.all(err <= budgets(probes, sets, dtype))
    # against the probe rounded to the stored type, decoding adds nothing beyond float32 arithmetic
    stored = relative_error(got, numpy_evaluate([p.astype(dtype) for p in probes], sets))
    report(f"{dtype} records vs the probe rounded to {dtype}", stored)
    assert stored.max() < FLOAT32_BUDGET


def test_attenuation_tail_and_high_degrees_match_evaluate(gl):
    rng = np.random.default_rng(7)
    probes = [random_probe(rng, p_degree=8, q_degree=3, t_degree=2, attenuation=(0.25, 0.1, 0.4), scale=0.2)
              for _ in range(2)]
    got, sets = decode(gl, probes, "float32")
    want = numpy_evaluate(probes, sets)
    err = relative_error(got, want)
    report("float32, degrees 8 / 3, tail 2, attenuation (0.25, 0.1, 0.4)", err)
    assert err.max() < FLOAT32_BUDGET
    # both new terms matter: without the tail, or with the talk's attenuation, the answer is far
    # off (the tail only at grazing views, where (1 - F0) B carries the reflection)
    no_tail = [dataclasses.replace(p, t=None, t_degree=-1) for p in probes]
    talk = [dataclasses.replace(p, attenuation=(0.5, 0.5, 0.5)) for p in probes]
    for other in (no_tail, talk):
        assert relative_error(numpy_evaluate(other, sets), want).max() > 100 * FLOAT32_BUDGET


#: view cases built around each probe light (:func:`light_views`)
LIGHT_CASES = ("peak", "grazing peak", "grazing view", "below horizon", "grazing light", "random")
LIGHT_ALPHAS = (0.25, 0.4, 0.7, 1.0)


def hemisphere(rng, n: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Unit directions at cosine ``mu`` to ``n`` ``(M, 3)``, uniform azimuth."""
    t1, t2 = tangent_frames(n)
    phi = rng.uniform(0, 2 * np.pi, len(n))[:, None]
    return mu[:, None] * n + np.sqrt(1 - mu * mu)[:, None] * (np.cos(phi) * t1 + np.sin(phi) * t2)


def light_views(rng, probe: ShExpProbe, per_case: int = 64):
    """``((n, v, alpha, f0), case)``: for each light d, normals at chosen n.d and views per LIGHT_CASES.

    peak: v the mirror of d (h = n); grazing peak: the same with n.d in [0.005, 0.1];
    grazing view: n.v in [0.001, 0.05]; below horizon: n.d < 0; grazing light: n.d in
    [0.001, 0.03]; random: n, v uniform.  Alphas cycle through LIGHT_ALPHAS, F0 through
    the QA's dielectric and gold.  A probe without lights gets random views only.
    """
    ns, vs, cases = [], [], []
    for d in probe.lights[:, :3].astype(np.float64) if len(probe.lights) else [None]:
        for case, name in enumerate(LIGHT_CASES if d is not None else ("random",)):
            m = per_case
            lo, hi = {"peak": (0.2, 1.0), "grazing peak": (0.005, 0.1), "grazing light": (0.001, 0.03)}.get(name, (0.1, 1.0))
            if d is None or name == "random":
                n = rng.standard_normal((m, 3))
                n /= np.linalg.norm(n, axis=1, keepdims=True)
            else:
                n = hemisphere(rng, np.tile(d, (m, 1)), rng.uniform(lo, hi, m)) * (-1 if name == "below horizon" else 1)
            if name in ("peak", "grazing peak"):
                v = 2 * np.sum(n * d, axis=1, keepdims=True) * n - d
            else:
                v = hemisphere(rng, n, rng.uniform(0.001, 0.05, m) if name == "grazing view" else np.sqrt(rng.random(m)))
            ns.append(n), vs.append(v / np.linalg.norm(v, axis=1, keepdims=True)), cases.append(np.full(m, case))
    n, v, case = np.concatenate(ns), np.concatenate(vs), np.concatenate(cases)
    i = np.arange(len(n))
    alpha = np.asarray(LIGHT_ALPHAS)[i % len(LIGHT_ALPHAS)]
    f0 = np.asarray([MATERIALS["dielectric"], MATERIALS["gold"]])[(i // len(LIGHT_ALPHAS)) % 2]
    return (n, v, alpha, f0), case


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_probe_lights_match_evaluate(gl, dtype):
    rng = np.random.default_rng(13)
    probes = [random_probe(rng, t_degree=2, attenuation=(0.25, 0.1, 0.0), lights=k, angle=(0.5, 14.0))
              for k in (1, 4, 0, 2)]
    probes[1].lights[0, 3:6] = (9e4, 7e4, 5e4)  # a sun: beyond float16's range, the powers stay float32
    probes[1].lights[1, 6] = 0.0  # a point light among the discs
    views = [light_views(rng, p) for p in probes]
    sets, case = [s for s, _ in views], np.concatenate([c for _, c in views])
    got = gpu_evaluate(gl, probe_buffer(probes, dtype), sets)
    want = numpy_evaluate(probes, sets)
    err = relative_error(got, want)
    for k, name in enumerate(LIGHT_CASES):
        report(f"{dtype} records with lights, {name}", err[case == k])
    # float16 records round the lights' directions too, which moves a light's term beyond the coefficients'
    # bound near the horizon (n.l -> 0) and on sharp lobes: they are held to the rounded probe alone
    assert np.all(np.isfinite(got)) and (dtype == "float16" or np.all(err <= budgets(probes, sets, dtype)))
    stored = relative_error(got, numpy_evaluate([p.astype(dtype) for p in probes], sets))
    report(f"{dtype} records with lights vs the probe rounded to {dtype}", stored)
    assert stored.max() < FLOAT32_BUDGET
    # the lights carry the peaks: without them the answer is far off there, and below the horizon they add nothing
    unlit = numpy_evaluate([dataclasses.replace(p, lights=None) for p in probes], sets)
    lit_off = relative_error(want, unlit)  # (lit - unlit) / unlit
    assert np.median(lit_off[case == 0]) > 0.1 and lit_off[case == 0].max() > 1e3 * FLOAT32_BUDGET
    alone = np.concatenate([np.full(len(s[2]), len(p.lights) == 1) for p, s in zip(probes, sets)])
    assert np.array_equal(unlit[alone & (case == 3)], want[alone & (case == 3)])


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_alpha_terms_and_disc_lights_match_evaluate(gl, dtype):
    """Alpha terms (P orders of degree 2 and 1, Q' of degree 1), P's lobe, a tail and disc lights 2 to 12 degrees
    wide."""
    rng = np.random.default_rng(19)
    probes = [random_probe(rng, t_degree=2, attenuation=(0.25, 0.1, 0.4), scale=0.1, lights=k, angle=(2.0, 12.0),
                           p_alpha_degrees=(2, 1), q_alpha_degree=1, p_lobe=(0.5, 2.0, 0.3, 2.0)) for k in (2, 0, 3)]
    views = [light_views(rng, p) for p in probes]
    sets = [tuple(np.concatenate([a, b]) for a, b in zip(s, r)) for (s, _), r in zip(views, sample_sets(probes, 19, 1024))]
    peak = np.concatenate([np.r_[c == 0, np.zeros(1024, bool)] if len(p.lights) else np.zeros(len(c) + 1024, bool)
                           for p, (_, c) in zip(probes, views)])
    got = gpu_evaluate(gl, probe_buffer(probes, dtype), sets)
    stored = [p.astype(dtype) for p in probes]
    want = numpy_evaluate(stored, sets)
    err = relative_error(got, want)
    report(f"{dtype} records with alpha terms and disc lights vs the probe rounded to {dtype}", err)
    assert np.all(np.isfinite(got)) and err.max() < FLOAT32_BUDGET
    # every new term matters: without either P order, Q', P's lean or sharpening, or with point lights the answer is far off
    for change in (dict(p_alpha=None, p_alpha_degrees=(), q_alpha=None, q_alpha_degree=-1), dict(p_lobe=(0.5, 2.0, 0.0, 1.0)), dict(p_lobe=(0.0, 1.0, 0.3, 2.0)),
                   dict(p_alpha=lambda p: p.p_alpha[:9], p_alpha_degrees=(2,)), dict(q_alpha=None, q_alpha_degree=-1)):
        other = [dataclasses.replace(p, **{k: f(p) if callable(f) else f for k, f in change.items()}) for p in stored]
        assert relative_error(numpy_evaluate(other, sets), want).max() > 10 * FLOAT32_BUDGET, change
    points = [dataclasses.replace(p, lights=np.c_[p.lights[:, :6], np.zeros(len(p.lights))]) for p in stored]
    assert relative_error(numpy_evaluate(points, sets), want)[peak].max() > 100 * FLOAT32_BUDGET


def test_version_1_light_buffers_decode(gl):
    """The older light layout (version 1, 6-float32 rows [d, P]) still decodes, as point lights."""
    rng = np.random.default_rng(21)
    probes = [random_probe(rng, lights=k) for k in (1, 2)]
    layout = BufferLayout(4, 2, -1, (0.25, 1.0), (0.5, 0.5, 0.5), "float16", 2, version=1)
    buffer = pack_records(layout, np.zeros((2, 3)), np.ones(2), np.stack([probe_coefficients(p) for p in probes]),
                          light_rows(probes))
    sets = [light_views(rng, p)[0] for p in probes]
    want = numpy_evaluate([dataclasses.replace(p.astype("float16"), lights=p.lights) for p in probes], sets)
    err = relative_error(gpu_evaluate(gl, buffer, sets), want)
    report("version-1 float16 records with point lights vs the rounded probe", err)
    assert err.max() < FLOAT32_BUDGET


def reference_weights(x: np.ndarray, manifest: dict) -> dict[int, float]:
    """Normalised blend weights ``{record: w}`` at ``x`` by the rules of docs/engine.md ("Blending")."""
    weights: dict[int, float] = {}
    records = manifest["records"]
    authored = range(manifest["authored"]["first"], manifest["authored"]["first"] + manifest["authored"]["count"])
    local = 0.0
    for k in authored:
        d2 = np.sum((x - np.asarray(records[k]["position"])) ** 2)
        w = max(1.0 - d2 / records[k]["influenceRadius"] ** 2, 0.0) ** 2
        if w > 0:
            weights[k] = weights.get(k, 0.0) + w
            local += w
    vol = manifest["volumes"][0]
    if local < 1.0:
        dims = np.asarray(vol["dims"])
        g = np.clip((x - np.asarray(vol["origin"])) / np.asarray(vol["spacing"]), 0, dims - 1)
        i0 = np.minimum(np.floor(g).astype(int), np.maximum(dims - 2, 0))
        f = g - i0
        corners = []
        for hi in np.ndindex(2, 2, 2):
            c = np.where(hi, np.minimum(i0 + 1, dims - 1), i0)
            w = np.prod(np.where(hi, f, 1 - f))
            rec = vol["cells"][vol["cellOffset"] + (c[0] * dims[1] + c[1]) * dims[2] + c[2]]
            if rec >= 0 and w > 0:
                corners.append((rec, w))
        present = sum(w for _, w in corners)
        for rec, w in corners:
            weights[rec] = weights.get(rec, 0.0) + w * (1.0 - local) / present
    total = sum(weights.values())
    return {k: w / total for k, w in weights.items()}


@pytest.mark.parametrize("with_lights", [False, True])
def test_blending_at_off_grid_points_matches_numpy(gl, tmp_path, with_lights):
    """SHE blends in log space (blended coefficients); probe lights linearly, with the same weights."""
    probes = probe_stage(str(tmp_path / "scene.usda"), seed=3)
    export_stage(str(tmp_path / "scene.usda"), str(tmp_path / "out"), dtype="float32")
    manifest = json.loads((tmp_path / "out" / "probes.json").read_text())
    buffer = (tmp_path / "out" / "probes.shexp").read_bytes()
    read = read_buffer(buffer)
    coefficients = read["coefficients"]
    template = next(iter(probes.values()))
    lights = np.zeros((len(coefficients), 3, 7), dtype=np.float32)  # record k: k % 4 lights, zero rows after
    if with_lights:
        light_rng = np.random.default_rng(17)
        for k in range(len(lights)):
            lights[k, :k % 4] = random_lights(light_rng, k % 4, angle=(0.0, 12.0))
        buffer = pack_records(layout_of(template, "float32", 3), read["position"], read["radius"], coefficients, lights)
    vol = manifest["volumes"][0]
    rng = np.random.default_rng(11)
    count = 256
    lo, hi = np.asarray(vol["origin"]) - 1.0, np.asarray(vol["origin"]) + np.asarray(vol["spacing"]) * (np.asarray(vol["dims"]) - 1) + 1.0
    x = rng.uniform(lo, hi + [0, 2.0, 0], (count, 3))  # off-grid, inside and around the grid, near ProbeA
    x[:40] = np.asarray(AUTHORED["/World/ProbeA"][0]) + rng.normal(0, 0.5, (40, 3))
    n, v, alpha, f0 = random_inputs(rng, count, (0.25, 1.0))
    inputs = np.stack([np.c_[n, alpha], np.c_[v, np.zeros(count)], np.c_[f0, np.zeros(count)], np.c_[x, np.zeros(count)]], axis=1)
    got = run_shader(gl, BLEND_MAIN, buffer, inputs.reshape(-1, 4), count, cells=vol["cells"], uniforms={
        "authored_count": manifest["authored"]["count"], "volume_origin": tuple(vol["origin"]),
        "volume_spacing": tuple(vol["spacing"]), "volume_dims": tuple(vol["dims"])})
    template = next(iter(probes.values()))
    want = np.empty((count, 3))
    blended_any_local = 0
    unlit = np.empty((count, 3))
    for s in range(count):
        weights = reference_weights(x[s], manifest)
        c = sum(w * coefficients[k] for k, w in weights.items())
        blended = ShExpProbe(p=c[:25], q=c[25:], p_degree=template.p_degree, q_degree=template.q_degree)
        e0, e1 = blended.terms(n[s:s + 1], v[s:s + 1], alpha[s])
        unlit[s] = (f0[s] * e0 + (1 - f0[s]) * e1)[0]
        for k, w in weights.items():  # the lights: a linear term, each probe's with its weight
            l0, l1 = light_terms(lights[k], n[s:s + 1], v[s:s + 1], alpha[s:s + 1])
            e0, e1 = e0 + w * l0, e1 + w * l1
        want[s] = (f0[s] * e0 + (1 - f0[s]) * e1)[0]
        blended_any_local += np.sum((x[s] - AUTHORED["/World/ProbeA"][0]) ** 2) < 2.5 ** 2
    err = relative_error(got, want)
    report(f"blend, off-grid points{', with lights' if with_lights else ''}", err)
    assert blended_any_local > 30 and err.max() < FLOAT32_BUDGET
    assert (relative_error(want, unlit).max() > 100 * FLOAT32_BUDGET) == with_lights


@pytest.mark.slow
def test_shipped_sample_exports_and_decodes(gl, tmp_path):
    """Bake the shipped courtyard (small settings), export it with the CLI, decode every probe."""
    from pxr import Usd

    from usd_shexp.cli import main
    from usd_shexp.usd.bake import BakeOptions, bake_stage

    layer = str(tmp_path / "baked" / "courtyard_probes.usda")
    baked = bake_stage(str(REPO / "samples" / "courtyard" / "courtyard.usda"), layer,
                       BakeOptions(capture_size=8, supersample=1, fit_samples=256, target_face=8, jobs=0))
    assert baked.exit_code == 0
    stage = Usd.Stage.Open(layer)
    for dtype in ("float32", "float16"):
        bundle = tmp_path / dtype
        assert main(["export", layer, "-o", str(bundle), "--dtype", dtype]) == 0
        assert sorted(os.listdir(bundle)) == ["dfg.exr", "dfg.f32", "probes.json", "probes.shexp", "shexp.glsl",
                                              f"volume_0.rgba{dtype[5:]}f"]  # the sample's one volume
        manifest = json.loads((bundle / "probes.json").read_text())
        probes = [read_probe(stage.GetPrimAtPath(r["prim"])) for r in manifest["records"]]
        assert len(probes) == manifest["probeCount"] == len(baked.baked) > 3
        # the default bake splits the dome's sun off as probe lights: they are decoded too
        assert manifest["lightsPerRecord"] >= 1 and sum(len(p.lights) for p in probes) >= len(probes) // 2
        sets = sample_sets(probes, samples=512)
        got = gpu_evaluate(gl, (bundle / "probes.shexp").read_bytes(), sets)
        report(f"shipped sample, {dtype}", relative_error(got, numpy_evaluate(probes, sets)))
        # the probes rounded to dtype with the lights as stored: version 3's shared sources (float32)
        stored = unpack_records((bundle / "probes.shexp").read_bytes())
        assert stored.layout.version == manifest["layoutVersion"] == 3
        rounded = [dataclasses.replace(p.astype(dtype), lights=stored.probe(k).lights) for k, p in enumerate(probes)]
        err = relative_error(got, numpy_evaluate(rounded, sets))
        report(f"shipped sample, {dtype}, vs the probes rounded to {dtype}", err)
        assert err.max() < FLOAT32_BUDGET
