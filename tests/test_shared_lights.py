"""Shared probe lights (layout version 3): each source drawn once per pixel in a blend (issue 23, item 3).

:func:`usd_shexp.export.light_table.share_lights` clusters the lights of a
buffer's records into one table of sources; a record lists the sources it
sees with its power.  The decoders (generic and specialised, on Mesa's
llvmpipe) merge the blended records' lists and draw each source once with
the blended power.  References: ``ShExpProbe.evaluate`` of the blended
probe (the blended coefficients, each source with its blended power) and the
per-probe light blend of layout version 2; the cost hooks
``SHEXP_COUNT_LIGHT`` / ``SHEXP_COUNT_BRDF`` count what a pixel draws.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from engine_fixtures import probe_stage, random_lights, random_probe
from test_shader import (  # noqa: F401  (gl: the module's GL context fixture)
    BLEND_MAIN, EVALUATE_MAIN, FLOAT32_BUDGET, gl, gpu_evaluate, light_views, numpy_evaluate, random_inputs,
    reference_weights, relative_error, report, run_shader, sample_sets,
)
from usd_shexp.export.light_table import share_lights
from usd_shexp.export.probe_buffer import (
    FLAG_SHARED_LIGHTS, layout_of, light_rows, pack_records, probe_coefficients, unpack_records,
)
from usd_shexp.export.shader_source import generic_shader, specialised_shader
from usd_shexp.model.probe_lights import light_terms
from usd_shexp.usd.export_stage import export_stage

SUN = np.array([0.45, 0.6, 0.66]) / np.linalg.norm([0.45, 0.6, 0.66])
COUNTERS = ("uint count_brdf = 0u, count_light = 0u;\n#define SHEXP_COUNT_BRDF() count_brdf += 1u\n"
            "#define SHEXP_COUNT_LIGHT() count_light += 1u\n")
#: 8 records blended with the weights in inputs 3 and 4; output E, or (lights drawn, GGX evaluations) with COUNTS
BLEND8_MAIN = EVALUATE_MAIN.split("    vec4 a")[0] + """    vec4 a = inputs[5u * i], b = inputs[5u * i + 1u], c = inputs[5u * i + 2u], w0 = inputs[5u * i + 3u], w1 = inputs[5u * i + 4u];
    ShexpBlend blend = shexp_blend_empty();
    for (int k = 0; k < 4; ++k) { shexp_blend_add(blend, uint(k), w0[k]); shexp_blend_add(blend, uint(k + 4), w1[k]); }
    vec3 e = shexp_evaluate_blend(blend, a.xyz, b.xyz, a.w, c.xyz);
    outputs[i] = COUNTS ? vec4(float(count_light), float(count_brdf), 0.0, 0.0) : vec4(e, 0.0);
}
"""


def sun_probes(rng, count=8, sun_angle=6.4):
    """Probes that all see the sun (directions within 0.2 degrees, diameters within 3 %, powers differing) and
    0 to 2 other disc lights of their own: default-like models."""
    probes = []
    for k in range(count):
        tilt = np.radians(0.2) * rng.uniform(-1, 1, 3)
        d = SUN + tilt - np.dot(tilt, SUN) * SUN
        sun = np.r_[d / np.linalg.norm(d), rng.uniform(20.0, 60.0, 3), sun_angle * rng.uniform(0.97, 1.03)]
        others = random_lights(rng, k % 3, power=(0.5, 5.0), angle=(2.0, 12.0))
        p = random_probe(rng, q_degree=3, t_degree=2, attenuation=(0.3, 0.1, 0.0), scale=0.1, p_alpha_degrees=(2, 1),
                         q_alpha_degree=1)
        probes.append(dataclasses.replace(p, lights=np.vstack([sun, others]).astype(np.float32)))
    return probes


def pack(probes, dtype, shared=True):
    rows = light_rows(probes)
    lights = share_lights(rows) if shared else rows
    layout = layout_of(probes[0], dtype, lights.slots if shared else rows.shape[1], shared=shared)
    return pack_records(layout, np.zeros((len(probes), 3)), np.ones(len(probes)),
                        np.stack([probe_coefficients(p) for p in probes]), lights)


def test_share_lights_clusters_one_source_per_light_seen_by_many_probes():
    rng = np.random.default_rng(3)
    probes = sun_probes(rng)
    table = share_lights(light_rows(probes))
    others = sum(len(p.lights) - 1 for p in probes)
    assert len(table.sources) == 1 + others  # the sun once, every other light its own source
    sun = table.index[:, 0]
    assert np.all(sun == sun[0]) and np.degrees(np.arccos(min(np.dot(table.sources[sun[0], :3], SUN), 1.0))) < 0.2
    for k, p in enumerate(probes):  # each record keeps its own powers; its sources ascending
        np.testing.assert_array_equal(np.sort(table.power[k][table.index[k] >= 0].sum(1)), np.sort(p.lights[:, 3:6].sum(1)))
        assert np.all(np.diff(table.index[k][table.index[k] >= 0]) > 0)
    # beyond the tolerances: 2 degrees apart (diameter 1 degree) or diameters 6 and 9 degrees: two sources
    pair = np.zeros((2, 1, 7))
    pair[:, 0, 3:6] = 10.0
    pair[0, 0, :3], pair[0, 0, 6] = SUN, 1.0
    turned = SUN + np.radians(2.0) * np.cross(SUN, [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(SUN, [0.0, 0.0, 1.0]))
    pair[1, 0, :3], pair[1, 0, 6] = turned / np.linalg.norm(turned), 1.0
    assert len(share_lights(pair).sources) == 2
    pair[1, 0, :3], pair[:, 0, 6] = SUN, (6.0, 9.0)
    assert len(share_lights(pair).sources) == 2
    pair[:, 0, 6] = (6.0, 7.0)  # 14 % apart: two sources; 8 %: one source of the power-weighted mean diameter
    assert len(share_lights(pair).sources) == 2
    pair[:, 0, 6] = (6.0, 6.5)
    merged = share_lights(pair)
    assert len(merged.sources) == 1 and abs(merged.sources[0, 3] - 6.25) < 1e-6


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_version_3_buffers_round_trip_and_decode_as_their_probes(gl, dtype):
    rng = np.random.default_rng(5)
    probes = sun_probes(rng, 4)
    buffer = pack(probes, dtype)
    read = unpack_records(buffer)
    assert read.layout.version == 3 and read.layout.flags & FLAG_SHARED_LIGHTS and read.table is not None
    assert len(read.table.sources) == 1 + sum(len(p.lights) - 1 for p in probes)
    decoded = [read.probe(k) for k in range(len(probes))]
    for k, p in enumerate(decoded):  # the sun moved by the clustering only, the other lights as they were
        assert len(p.lights) == len(probes[k].lights)
        np.testing.assert_allclose(np.sort(p.lights[:, 3:6].sum(1)), np.sort(probes[k].lights[:, 3:6].sum(1)), rtol=1e-6)
    sets = [tuple(np.concatenate([a, b]) for a, b in zip(s, light_views(rng, p, 16)[0]))
            for s, p in zip(sample_sets(decoded, seed=7, samples=256), decoded)]
    want = numpy_evaluate(decoded, sets)
    for name, decoder in (("generic", None), ("specialised", specialised_shader(read.layout, False))):
        err = relative_error(gpu_evaluate(gl, buffer, sets, decoder=decoder), want)
        report(f"version 3 {dtype}, {name} decoder vs evaluate of the decoded probe", err)
        assert np.all(np.isfinite(err)) and err.max() < FLOAT32_BUDGET


def blend8(ctx, buffer, decoder, n, v, alpha, f0, weights, counts=False):
    m = len(alpha)
    inputs = np.stack([np.c_[n, alpha], np.c_[v, np.zeros(m)], np.c_[f0, np.zeros(m)], weights[:, :4], weights[:, 4:]], 1)
    main = BLEND8_MAIN.replace("COUNTS", "true" if counts else "false")
    return run_shader(ctx, main, buffer, inputs.reshape(-1, 4), m, decoder=COUNTERS + decoder)


def test_an_8_probe_blend_draws_each_source_once_at_two_ggx_a_light(gl):
    """Done-when of issue 23: in a volume blend no light is evaluated more than once per pixel, at most 2 BRDF
    evaluations a light; the result is the blended probe's evaluate (each source at its blended power) and the
    per-probe light blend of version 2 (the sources coincide to within 0.2 degrees)."""
    rng = np.random.default_rng(11)
    probes = sun_probes(rng)
    shared, separate = pack(probes, "float32"), pack(probes, "float32", shared=False)
    read = unpack_records(shared)
    m = 512
    n, v, alpha, f0 = random_inputs(rng, m, probes[0].alpha_range)
    v[:128] = 2 * np.sum(n[:128] * SUN, 1, keepdims=True) * n[:128] - SUN  # the sun's mirror peak
    keep = np.sum(n * v, 1) > 1e-3
    n, v, alpha, f0 = n[keep], v[keep], alpha[keep], f0[keep]
    m = len(alpha)
    weights = rng.dirichlet(np.ones(8), m)
    want, per_probe = np.empty((m, 3)), np.empty((m, 3))
    for s in range(m):
        w = weights[s]
        blended = dataclasses.replace(read.probe(0), lights=np.zeros((0, 7)))
        coeffs = np.einsum("k,kij->ij", w, read.coefficients)
        sizes = np.cumsum([len(blended.p), len(blended.q), len(blended.t), len(blended.p_alpha)])
        p, q, t, pa, qa = np.split(coeffs, sizes)
        rows = np.c_[read.table.sources[:, :3], np.zeros((len(read.table.sources), 3)), read.table.sources[:, 3]]
        for k in range(8):
            used = read.table.index[k] >= 0
            rows[read.table.index[k][used], 3:6] += w[k] * read.table.power[k][used]
        blended = dataclasses.replace(blended, p=p, q=q, t=t, p_alpha=pa, q_alpha=qa, lights=rows.astype(np.float32))
        want[s] = blended.evaluate(n[s:s + 1], v[s:s + 1], alpha[s:s + 1], f0[s:s + 1])[0]
        e0, e1 = dataclasses.replace(blended, lights=np.zeros((0, 7))).terms(n[s:s + 1], v[s:s + 1], alpha[s])
        for k in range(8):  # version 2's blend: each probe's own lights with its weight
            l0, l1 = light_terms(probes[k].lights, n[s:s + 1], v[s:s + 1], alpha[s:s + 1])
            e0, e1 = e0 + w[k] * l0, e1 + w[k] * l1
        per_probe[s] = (f0[s] * e0 + (1 - f0[s]) * e1)[0]
    sources = len(read.table.sources)
    rows_drawn = sum(len(p.lights) for p in probes)
    for name, decoder in (("generic", generic_shader()), ("specialised", specialised_shader(read.layout, False))):
        got = blend8(gl, shared, decoder, n, v, alpha, f0, weights)
        err = relative_error(got, want)
        report(f"8-probe blend, shared lights, {name} vs the blended probe's evaluate", err)
        report(f"8-probe blend, shared lights, {name} vs the per-probe light blend", relative_error(got, per_probe))
        assert err.max() < FLOAT32_BUDGET and relative_error(got, per_probe).max() < 0.05
        drawn = blend8(gl, shared, decoder, n, v, alpha, f0, weights, counts=True)
        lights, ggx = drawn[:, 0], drawn[:, 1]
        print(f"{name}: lights drawn a pixel {lights.mean():.2f} (max {lights.max():.0f}; sources {sources}, "
              f"rows of the 8 records {rows_drawn}), GGX {ggx.mean():.2f} (max {ggx.max():.0f})")
        assert lights.max() <= sources and np.all(ggx <= 2 * lights)
        assert np.all(lights == sources)  # every source seen by some blended probe, each once
        old_layout = unpack_records(separate).layout
        old = blend8(gl, separate, decoder if name == "generic" else specialised_shader(old_layout, False),
                     n, v, alpha, f0, weights, counts=True)
        assert old[:, 0].max() == rows_drawn > sources  # version 2: the sun drawn 8 times


def test_blends_of_authored_and_volume_probes_draw_the_stage_table(gl, tmp_path):
    """``shexp_blend_at`` (authored probes by influence, the volume filling in) over a version-3 buffer: both
    decoders equal the numpy blend (blended coefficients; each source of the stage's table at its blended
    power, which is each probe's decoded lights with its weight) at off-grid points."""
    probe_stage(str(tmp_path / "scene.usda"), seed=3)
    export_stage(str(tmp_path / "scene.usda"), str(tmp_path / "out"), dtype="float32")
    manifest = json.loads((tmp_path / "out" / "probes.json").read_text())
    read = unpack_records((tmp_path / "out" / "probes.shexp").read_bytes())
    count = len(read.positions)
    rng = np.random.default_rng(17)
    lights = np.zeros((count, 3, 7), np.float32)
    sun = np.r_[SUN, 30.0, 28.0, 25.0, 6.4]
    for k in range(count):  # the sun in every other record (power varying), 0 to 2 lights of its own
        own = random_lights(rng, k % 3, angle=(1.0, 12.0))
        rows = ([sun * np.r_[1, 1, 1, rng.uniform(0.5, 1.5, 3), 1]] if k % 2 else []) + list(own)
        lights[k, :len(rows)] = np.reshape(rows, (-1, 7))
    table = share_lights(lights)
    layout = layout_of(read.probe(0), "float32", table.slots, shared=True)
    buffer = pack_records(layout, read.positions, read.radii, read.coefficients, table)
    decoded = unpack_records(buffer)
    suns = count // 2
    assert len(decoded.table.sources) == np.count_nonzero(np.any(lights[..., :3] != 0, -1)) - suns + 1  # one sun
    vol = manifest["volumes"][0]
    m = 256
    lo = np.asarray(vol["origin"]) - 1.0
    x = rng.uniform(lo, lo + 2.0 + np.asarray(vol["spacing"]) * (np.asarray(vol["dims"]) - 1), (m, 3))
    n, v, alpha, f0 = random_inputs(rng, m, (0.25, 1.0))
    inputs = np.stack([np.c_[n, alpha], np.c_[v, np.zeros(m)], np.c_[f0, np.zeros(m)], np.c_[x, np.zeros(m)]], axis=1)
    uniforms = {"authored_count": manifest["authored"]["count"], "volume_origin": tuple(vol["origin"]),
                "volume_spacing": tuple(vol["spacing"]), "volume_dims": tuple(vol["dims"])}
    want = np.empty((m, 3))
    base = read.probe(0)
    for s in range(m):
        weights = reference_weights(x[s], manifest)
        c = sum(w * read.coefficients[k] for k, w in weights.items())
        e0, e1 = dataclasses.replace(base, p=c[:len(base.p)], q=c[len(base.p):]).terms(n[s:s + 1], v[s:s + 1], alpha[s])
        for k, w in weights.items():
            l0, l1 = light_terms(decoded.lights[k], n[s:s + 1], v[s:s + 1], alpha[s:s + 1])
            e0, e1 = e0 + w * l0, e1 + w * l1
        want[s] = (f0[s] * e0 + (1 - f0[s]) * e1)[0]
    for name, decoder in (("generic", None), ("specialised", specialised_shader(layout))):
        got = run_shader(gl, BLEND_MAIN, buffer, inputs.reshape(-1, 4), m, cells=vol["cells"], uniforms=uniforms,
                         decoder=decoder)
        err = relative_error(got, want)
        report(f"shexp_blend_at over shared lights, {name}", err)
        assert np.all(np.isfinite(got)) and err.max() < FLOAT32_BUDGET
