"""The specialised decoder (``usd-shexp export``'s shexp.glsl) on llvmpipe: the same numbers as the generic one.

:func:`usd_shexp.export.shader_source.specialised_shader` writes the decoder of
one buffer's layout (its model as compile-time constants, straight-line SH
sums).  Each case packs random probes, runs both decoders on Mesa's llvmpipe
(the helpers of ``test_shader.py``) and compares them with
``ShExpProbe.evaluate`` of the probes rounded to the stored type (1e-3
relative, docs/engine.md's budget) and with each other.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from engine_fixtures import probe_stage, random_lights, random_probe
from test_shader import (  # noqa: F401  (gl: the module's GL context fixture)
    BLEND_MAIN, FLOAT32_BUDGET, gl, gpu_evaluate, light_views, numpy_evaluate, probe_buffer, random_inputs,
    relative_error, report, run_shader, sample_sets,
)
from usd_shexp.export.probe_buffer import layout_of, pack_records, unpack_records
from usd_shexp.export.shader_source import specialised_shader
from usd_shexp.usd.export_stage import export_stage

#: probe families: the talk's model; high degrees with a tail; alpha terms, P's lobe, tail and disc lights; a sun
FAMILIES = {
    "talk": dict(),
    "degrees 8/3, tail 2": dict(p_degree=8, q_degree=3, t_degree=2, attenuation=(0.25, 0.1, 0.4), scale=0.2),
    "default-like": dict(q_degree=3, t_degree=2, attenuation=(0.3, 0.1, 0.0), scale=0.1, lights=3, angle=(0.5, 12.0),
                         p_alpha_degrees=(2, 1), q_alpha_degree=1, p_lobe=(0.5, 2.0, 0.4, 1.0)),
    "one alpha order, lobe e=3": dict(t_degree=1, attenuation=(0.2, 0.0, 0.3), scale=0.1, lights=1, angle=(0.0, 4.0),
                                      p_alpha_degrees=(1,), p_lobe=(0.4, 3.0, 0.2, 1.5)),
}


@pytest.mark.parametrize("dtype", ["float32", "float16"])
@pytest.mark.parametrize("family", list(FAMILIES))
def test_specialised_decoder_matches_evaluate_and_the_generic_decoder(gl, family, dtype):
    rng = np.random.default_rng(31)
    kwargs = FAMILIES[family]
    probes = [random_probe(rng, **kwargs) for _ in range(3)]
    buffer = probe_buffer(probes, dtype)
    decoder = specialised_shader(unpack_records(buffer).layout)
    sets = sample_sets(probes, seed=3, samples=1024)
    if kwargs.get("lights"):  # views around each light too
        sets = [tuple(np.concatenate([a, b]) for a, b in zip(s, light_views(rng, p, 32)[0])) for s, p in zip(sets, probes)]
    got = gpu_evaluate(gl, buffer, sets, decoder=decoder)
    generic = gpu_evaluate(gl, buffer, sets)
    want = numpy_evaluate([p.astype(dtype) for p in probes], sets)
    err, between = relative_error(got, want), relative_error(got, generic)
    report(f"specialised, {family}, {dtype} vs the rounded probe", err)
    report(f"specialised vs generic, {family}, {dtype}", between)
    assert np.all(np.isfinite(got)) and err.max() < FLOAT32_BUDGET and between.max() < FLOAT32_BUDGET
    # the constants are the buffer's: the decoder of another model draws something else
    other = dict(kwargs, attenuation=(0.5, 0.5, 0.5)) if kwargs else dict(p_degree=3)
    wrong = specialised_shader(layout_of(random_probe(rng, **other), dtype, unpack_records(buffer).layout.lights))
    assert relative_error(gpu_evaluate(gl, buffer, sets, decoder=wrong), want).max() > 100 * FLOAT32_BUDGET


def test_specialised_blend_matches_the_generic_blend(gl, tmp_path):
    """The exported decoder's shexp_evaluate_blend at off-grid points, records with 0 to 3 disc lights."""
    probe_stage(str(tmp_path / "scene.usda"), seed=5, t_degree=2, attenuation=(0.3, 0.1, 0.0), p_alpha_degrees=(2, 1),
                q_alpha_degree=1, q_degree=3, p_lobe=(0.5, 2.0, 0.4, 1.0), scale=0.1)
    export_stage(str(tmp_path / "scene.usda"), str(tmp_path / "out"), dtype="float16")
    manifest = json.loads((tmp_path / "out" / "probes.json").read_text())
    records = unpack_records((tmp_path / "out" / "probes.shexp").read_bytes())
    count = len(records.positions)
    lights = np.zeros((count, 3, 7), np.float32)
    light_rng = np.random.default_rng(23)
    for k in range(count):
        lights[k, :k % 4] = random_lights(light_rng, k % 4, angle=(0.0, 12.0))
    layout = layout_of(records.probe(0), "float16", 3)
    buffer = pack_records(layout, records.positions, records.radii, records.coefficients, lights)
    vol = manifest["volumes"][0]
    rng = np.random.default_rng(29)
    m = 512
    lo = np.asarray(vol["origin"])
    x = rng.uniform(lo - 1.0, lo + np.asarray(vol["spacing"]) * (np.asarray(vol["dims"]) - 1) + 1.0, (m, 3))
    n, v, alpha, f0 = random_inputs(rng, m, layout.alpha_range)
    inputs = np.stack([np.c_[n, alpha], np.c_[v, np.zeros(m)], np.c_[f0, np.zeros(m)], np.c_[x, np.zeros(m)]], axis=1)
    uniforms = {"authored_count": manifest["authored"]["count"], "volume_origin": tuple(vol["origin"]),
                "volume_spacing": tuple(vol["spacing"]), "volume_dims": tuple(vol["dims"])}
    run = lambda decoder: run_shader(gl, BLEND_MAIN, buffer, inputs.reshape(-1, 4), m, cells=vol["cells"],  # noqa: E731
                                     uniforms=uniforms, decoder=decoder)
    got, generic = run(specialised_shader(layout)), run(None)
    err = relative_error(got, generic)
    report("specialised blend vs generic blend, float16, lights", err)
    assert np.all(np.isfinite(got)) and err.max() < FLOAT32_BUDGET


def test_a_decoder_without_the_point_light_branch_draws_disc_lights_alike(gl):
    """``specialised_shader(layout, point_lights=False)`` (what export writes when no light is a point) draws
    disc lights as the full decoder does; a point light then adds nothing."""
    rng = np.random.default_rng(37)
    probes = [random_probe(rng, t_degree=2, attenuation=(0.3, 0.1, 0.0), lights=3, angle=(1.0, 12.0)) for _ in range(2)]
    buffer = probe_buffer(probes, "float32")
    layout = unpack_records(buffer).layout
    sets = [light_views(rng, p, 16)[0] for p in probes]
    want = numpy_evaluate(probes, sets)
    err = relative_error(gpu_evaluate(gl, buffer, sets, decoder=specialised_shader(layout, False)), want)
    report("specialised without point lights, disc lights", err)
    assert err.max() < FLOAT32_BUDGET
    probes[0].lights[0, 6] = 0.0  # a point light: this decoder leaves it out, the full one draws it
    point = probe_buffer(probes, "float32")
    full = gpu_evaluate(gl, point, sets, decoder=specialised_shader(layout, True))
    assert relative_error(full, numpy_evaluate(probes, sets)).max() < FLOAT32_BUDGET
    unlit = [dataclasses.replace(probes[0], lights=probes[0].lights[1:])] + probes[1:]
    got = gpu_evaluate(gl, point, sets, decoder=specialised_shader(layout, False))
    assert relative_error(got, numpy_evaluate(unlit, sets)).max() < FLOAT32_BUDGET
