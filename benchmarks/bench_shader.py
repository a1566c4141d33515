"""Per-pixel cost of the exported decoder on llvmpipe against a split-sum lookup, in one run (issue 23).

Usage:  python benchmarks/bench_shader.py [--repeats 5] [--capture-size 32] [--decoders generic,specialised] [--json]

The shipped courtyard (samples/courtyard) is baked into a temporary folder
with every fit preset (usd_shexp.fitting.fit_settings.PRESETS) and with the
default at ``--probe-lights 0``, each exported as float16.  For each, on
Mesa's llvmpipe with one thread (LP_NUM_THREADS=1), compute dispatches of
256 x 256 pixels with random n, v (hemisphere of n), alpha in [0.05, 1] and F0
(hashed per pixel in the shader, so no input buffer is read):

* ``1 probe``: ``shexp_evaluate`` of the record with the most probe lights
  (its index taken modulo the header's probe count, so that the compiler
  cannot fold the record's address into constants, as it could not in an
  engine: with a constant record llvmpipe runs the default's SH sums 5x faster);
* ``8 probes``: ``shexp_blend_add_volume`` + ``shexp_evaluate_blend`` at a
  random point of the volume cell whose 8 corners all hold probes (the one
  with the most lights);
* ``8 probes, texture`` (the specialised decoder): ``shexp_evaluate_volume_texture`` at the same
  point, the volume's exported 3D texture bound (linear filter): the sampler blends the 8 corners, one
  trilinear fetch a coefficient slice and one a light slot of the cell's sources (docs/engine.md,
  "Volume textures");
* the split-sum lookup in the same run: one trilinear ``textureLod`` of an
  RGBA16F face-128 cube with its 8 mips (lod = sqrt(alpha) 7) times
  ``F0 A + B`` from one bilinear fetch of an RG16F 64 x 64 DFG texture; for 8
  probes 8 such cubes blended linearly with the same trilinear weights.

Printed per variant (its kernels and the split-sum lookups timed in the same
interleaved rounds, so each ratio compares dispatches run side by side) and decoder (``generic``: the package's shexp.glsl, every
model value read from the header; ``specialised``: the ``shexp.glsl`` that
``usd-shexp export`` wrote, the buffer's model as constants): ns per pixel (median of
``--repeats`` rounds, a warm-up first; the process's CPU time, which a busy machine disturbs far less
than wall time), the ratio to split-sum, data
bytes read per pixel (coefficients and light rows of every evaluated probe,
DFG texels, volume cells; split-sum: 2 x 8 RGBA16F texels a cube and 4 RG16F
DFG texels), GGX BRDF evaluations and probe lights drawn per pixel (counted
by the decoder's ``SHEXP_COUNT_BRDF`` / ``SHEXP_COUNT_LIGHT`` hooks, averaged
over the pixels), and SPIR-V instructions after ``glslangValidator -V`` and
``spirv-opt -O`` (the instructions inside functions, less those of the same
kernel with the decoder call replaced by its inputs) where the tools exist.
llvmpipe is a CPU rasteriser: loads are dear there and an untaken branch
still runs; a GPU is ALU-bound where llvmpipe is load-bound.
"""

from __future__ import annotations

import os

os.environ.setdefault("LP_NUM_THREADS", "1")  # before any GL context: one llvmpipe thread

import argparse  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from usd_shexp.export.dfg_files import dfg_texels  # noqa: E402
from usd_shexp.export.probe_buffer import unpack_records  # noqa: E402
from usd_shexp.export.shader_source import generic_shader  # noqa: E402
from usd_shexp.export.volume_texture import coefficient_slices  # noqa: E402
from usd_shexp.fitting.fit_settings import PRESETS  # noqa: E402
from usd_shexp.plugins import register_plugins  # noqa: E402

PIXELS = 256 * 256
LOCAL = 64
CUBE_FACE, CUBE_MIPS = 128, 8
VOLUME_UNIT = 10  # the volume texture's unit (the split-sum cubes take 1 .. 8, its DFG 9)

HARNESS = """
layout(std430, binding = 3) writeonly buffer Outputs { vec4 outputs[]; };
uint bench_hash(uint x) { x ^= x >> 16; x *= 0x7feb352du; x ^= x >> 15; x *= 0x846ca68bu; x ^= x >> 16; return x; }
float bench_rnd(inout uint s) { s = bench_hash(s); return float(s >> 8) * (1.0 / 16777216.0); }
vec3 bench_sphere(inout uint s) {
    float z = 2.0 * bench_rnd(s) - 1.0, phi = 6.2831853 * bench_rnd(s), r = sqrt(max(1.0 - z * z, 0.0));
    return vec3(r * cos(phi), r * sin(phi), z);
}
void main() {
    uint i = gl_GlobalInvocationID.x;
    uint s = i * 2654435761u + 12345u;
    vec3 n = bench_sphere(s), v = bench_sphere(s);
    if (dot(n, v) < 0.0) v = -v;
    float alpha = mix(0.05, 1.0, bench_rnd(s));
    vec3 f0 = mix(vec3(0.02), vec3(1.0), vec3(bench_rnd(s), bench_rnd(s), bench_rnd(s)));
    vec3 f = vec3(bench_rnd(s), bench_rnd(s), bench_rnd(s));
    vec3 e = EVAL;
    outputs[i] = vec4(e, COUNT);
}
"""

SPLIT_SUM = """
layout(binding = 1) uniform samplerCube ss_cube[8];
layout(binding = 9) uniform sampler2D ss_dfg;
vec3 ss_probe(int k, vec3 r, float lod) { return textureLod(ss_cube[k], r, lod).rgb; }
vec3 split_sum(vec3 n, vec3 v, float alpha, vec3 f0, vec3 f, int probes) {
    float nv = clamp(dot(n, v), 0.0, 1.0);
    vec3 r = reflect(-v, n);
    float lod = sqrt(alpha) * 7.0;
    vec3 c = vec3(0.0);
    if (probes == 1) c = ss_probe(0, r, lod);
    else {  // the 8 corners' trilinear weights, the cubes by constant index
        vec3 g = vec3(1.0) - f;
        c = g.x * g.y * g.z * ss_probe(0, r, lod) + g.x * g.y * f.z * ss_probe(1, r, lod)
          + g.x * f.y * g.z * ss_probe(2, r, lod) + g.x * f.y * f.z * ss_probe(3, r, lod)
          + f.x * g.y * g.z * ss_probe(4, r, lod) + f.x * g.y * f.z * ss_probe(5, r, lod)
          + f.x * f.y * g.z * ss_probe(6, r, lod) + f.x * f.y * f.z * ss_probe(7, r, lod);
    }
    vec2 ab = texture(ss_dfg, vec2(nv, sqrt(alpha)) * (63.0 / 64.0) + 0.5 / 64.0).xy;
    return c * (f0 * ab.x + ab.y);
}
"""

SPLIT_SUM_KERNELS = {f"ss{p}": (SPLIT_SUM, f"split_sum(n, v, alpha, f0, f, {p})") for p in (1, 8)}
#: the harness alone (the decoder call replaced by its inputs): subtracted from the SPIR-V counts
NULL_KERNEL = ("", "n + v + f0 * alpha")
COUNTERS = "uint bench_brdf = 0u, bench_light = 0u;\n#define SHEXP_COUNT_BRDF() bench_brdf += 1u\n#define SHEXP_COUNT_LIGHT() bench_light += 1u\n"


def variants() -> dict[str, dict]:
    """``{name: bake overrides}``: every fit preset, and the default without probe lights."""
    out = {("default" if name == "default" else f"--fit-preset {name}"): dict(fit_preset=name) for name in PRESETS}
    out["default, --probe-lights 0"] = dict(fit_preset="default", probe_lights=0)
    return dict(sorted(out.items(), key=lambda kv: (kv[0] == "default", "lights 0" in kv[0], kv[0])))


def bake_variant(folder: Path, options: dict, capture_size: int, per_probe: bool = False) -> Path:
    """Bake the courtyard with ``options`` and export it as float16; returns the bundle folder (``per_probe``:
    also exported with each record's own light rows, layout version 2, into the folder ``engine_per_probe``)."""
    from usd_shexp.usd.bake import BakeOptions, bake_stage  # pxr (the bake) only when run
    from usd_shexp.usd.export_stage import export_stage

    layer = folder / "courtyard_probes.usda"
    report = bake_stage(str(ROOT / "samples" / "courtyard" / "courtyard.usda"), str(layer),
                        BakeOptions(capture_size=capture_size, supersample=1, jobs=0, **options))
    if report.exit_code != 0:
        raise SystemExit(f"bake of the courtyard failed ({options})")
    export_stage(str(layer), str(folder / "engine"), dtype="float16")
    if per_probe:
        export_stage(str(layer), str(folder / "engine_per_probe"), dtype="float16", shared_lights=False)
    return folder / "engine"


def pick_cell(manifest: dict, light_counts: list[int]):
    """``(volume, lower corner cell)`` of the full cell with the most lights (all 8 corners hold probes)."""
    best = None
    for vol in manifest["volumes"]:
        nx, ny, nz = vol["dims"]
        for i in range(nx - 1):
            for j in range(ny - 1):
                for k in range(nz - 1):
                    recs = [vol["cells"][vol["cellOffset"] + ((i + a) * ny + j + b) * nz + k + c]
                            for a in (0, 1) for b in (0, 1) for c in (0, 1)]
                    if min(recs) >= 0:
                        key = sum(light_counts[r] for r in recs)
                        if best is None or key > best[0]:
                            best = (key, vol, (i, j, k))
    if best is None:
        raise SystemExit("the sample's volume has no cell with 8 probes")
    return best[1], best[2]


def glsl_vec(x) -> str:
    return "(" + ", ".join(f"{float(c)!r}" for c in x) + ")"


def without_coefficient_loads(decoder: str) -> str:
    """The specialised decoder with each coefficient word load replaced by a value made from the record index
    (no memory access, the same arithmetic after it): what its SH part costs without its loads (``--ablate``)."""
    return re.sub(r"shexp_quads\[base \+ (\d+)u\]", lambda m: f"(uvec4(0x3c003c00u + {m.group(1)}u * 16u) ^ uvec4(rec & 1u))",
                  decoder)


def kernels(bundle: Path, decoder_name: str, generic: str | None = None) -> dict[str, str]:
    """Compute-shader bodies (after the #version line) of the 1-probe and 8-probe cases and the null harness
    (decoder ``specialised-no-loads``: :func:`without_coefficient_loads`)."""
    manifest = json.loads((bundle / "probes.json").read_text())
    layout = unpack_records((bundle / "probes.shexp").read_bytes()).layout
    decoder = (generic or generic_shader()) if decoder_name == "generic" else (bundle / "shexp.glsl").read_text()
    if decoder_name == "specialised-no-loads":
        decoder = without_coefficient_loads(decoder)
    lights = [r["lights"] for r in manifest["records"]]
    record = int(np.argmax(lights))
    vol, cell = pick_cell(manifest, lights)
    lo = np.asarray(vol["origin"]) + np.asarray(cell) * np.asarray(vol["spacing"])
    volume = (f"ShexpVolume(vec3{glsl_vec(vol['origin'])}, vec3{glsl_vec(vol['spacing'])}, "
              f"ivec3({', '.join(str(d) for d in vol['dims'])}), {vol['cellOffset']})")
    blend = (f"bench_blend(vec3{glsl_vec(lo)} + vec3{glsl_vec(vol['spacing'])} * (0.02 + 0.96 * f), n, v, alpha, f0)")
    helper = (f"vec3 bench_blend(vec3 x, vec3 n, vec3 v, float alpha, vec3 f0) {{\n"
              f"    ShexpBlend b = shexp_blend_empty();\n    shexp_blend_add_volume(b, {volume}, x, 1.0);\n"
              f"    return shexp_evaluate_blend(b, n, v, alpha, f0);\n}}\n")
    out = {"null": NULL_KERNEL, "she1": (decoder, f"shexp_evaluate(({record}u + shexp_probe_count()) % shexp_probe_count(), n, v, alpha, f0)"),
           "she8": (decoder + helper, blend), "_meta": (manifest, layout, record, cell)}
    tex = vol.get("texture")
    if decoder_name.startswith("specialised") and tex:  # the same point through the volume texture (docs/engine.md)
        vt = (f"ShexpVolumeTexture(vec3{glsl_vec(vol['origin'])}, vec3{glsl_vec(vol['spacing'])}, "
              f"ivec3({', '.join(str(d) for d in vol['dims'])}), {tex['lightSlots']})")
        out["she8tex"] = (decoder, f"shexp_evaluate_volume_texture({vt}, vec3{glsl_vec(lo)} + vec3{glsl_vec(vol['spacing'])} "
                                   "* (0.02 + 0.96 * f), n, v, alpha, f0)")
    return out


def source(lib: str, ev: str, count: bool = False, version: int = 430) -> str:
    head = (f"#version {version}\nlayout(local_size_x = {LOCAL}) in;\n#define SHEXP_VOLUME_UNIT {VOLUME_UNIT}\n"
            + (COUNTERS if count else ""))
    main = HARNESS.replace("EVAL", ev).replace("COUNT", "float(bench_brdf) + 1024.0 * float(bench_light)" if count else "0.0")
    return head + lib + main


class Runner:
    """A moderngl context with the resources bound: the probe buffer, cells, both DFG textures and 8 cubes."""

    def __init__(self):
        import moderngl

        self.mgl = moderngl
        self.ctx = moderngl.create_standalone_context(backend="egl", require=430)
        rng = np.random.default_rng(0)
        self.keep = []
        texels = dfg_texels()
        size = texels.shape[0]
        dfg = self.ctx.texture((size, size), 2, texels.astype("<f4").tobytes(), dtype="f4")
        dfg.filter = (moderngl.NEAREST, moderngl.NEAREST)
        dfg.use(location=0)
        ssdfg = self.ctx.texture((size, size), 2, texels.astype("<f2").tobytes(), dtype="f2")
        ssdfg.filter = (moderngl.LINEAR, moderngl.LINEAR)
        ssdfg.use(location=9)
        self.keep += [dfg, ssdfg]
        for k in range(8):
            cube = self.ctx.texture_cube((CUBE_FACE, CUBE_FACE), 4,
                                         rng.uniform(0, 4, 6 * CUBE_FACE * CUBE_FACE * 4).astype("<f2").tobytes(), dtype="f2")
            cube.build_mipmaps()
            cube.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            cube.use(location=1 + k)
            self.keep.append(cube)
        self.out = self.ctx.buffer(reserve=16 * PIXELS)
        self.out.bind_to_storage_buffer(3)

    def bind(self, bundle: Path) -> None:
        manifest = json.loads((bundle / "probes.json").read_text())
        cells = [c for v in manifest["volumes"] for c in v["cells"]] or [-1]
        for buf in getattr(self, "data", []):
            buf.release()
        self.data = [self.ctx.buffer((bundle / "probes.shexp").read_bytes()), self.ctx.buffer(np.asarray(cells, "<i4").tobytes())]
        for binding, buf in enumerate(self.data):
            buf.bind_to_storage_buffer(binding)
        for vol in manifest["volumes"][:1]:  # the volume the 8-probe case samples
            tex = vol.get("texture")
            if tex:
                dtype = "f2" if tex["format"] == "RGBA16F" else "f4"
                volume = self.ctx.texture3d(tuple(tex["size"]), 4, (bundle / tex["file"]).read_bytes(), dtype=dtype)
                volume.filter = (self.mgl.LINEAR, self.mgl.LINEAR)
                volume.repeat_x = volume.repeat_y = volume.repeat_z = False
                volume.use(location=VOLUME_UNIT)
                self.data.append(volume)

    def time(self, sources: list[str], repeats: int) -> list[float]:
        """Median ns per pixel of each source over ``repeats`` rounds that dispatch every source once in turn
        (interleaved, so a busy machine slows all alike; one warm-up round first)."""
        shaders = [self.ctx.compute_shader(src) for src in sources]
        times = [[] for _ in shaders]
        for rep in range(repeats + 1):
            for shader, out in zip(shaders, times):
                self.ctx.finish()
                t = time.process_time()
                shader.run(group_x=PIXELS // LOCAL)
                self.ctx.finish()
                out.append(time.process_time() - t)
        for shader in shaders:
            shader.release()
        return [float(np.median(t[1:])) / PIXELS * 1e9 for t in times]

    def counts(self, src: str) -> tuple[float, float]:
        """Mean GGX evaluations and probe lights drawn per pixel."""
        shader = self.ctx.compute_shader(src)
        shader.run(group_x=PIXELS // LOCAL)
        w = np.frombuffer(self.out.read(), "<f4").reshape(-1, 4)[:, 3].astype(np.int64)
        shader.release()
        return float(np.mean(w % 1024)), float(np.mean(w // 1024))


def spirv_instructions(src: str) -> int | None:
    """Instructions inside functions of ``src`` after glslangValidator -V and spirv-opt -O (None: no tools)."""
    tools = [shutil.which(t) for t in ("glslangValidator", "spirv-opt", "spirv-dis")]
    if not all(tools):
        return None
    with tempfile.TemporaryDirectory() as tmp:
        comp, spv, opt = (os.path.join(tmp, n) for n in ("k.comp", "k.spv", "o.spv"))
        Path(comp).write_text(src)
        subprocess.run([tools[0], "-V", "-S", "comp", comp, "-o", spv], check=True, capture_output=True)
        subprocess.run([tools[1], "-O", spv, "-o", opt], check=True, capture_output=True)
        text = subprocess.run([tools[2], opt], check=True, capture_output=True, text=True).stdout
    inside, count = False, 0
    for line in text.splitlines():
        op = line.split("=")[-1].split()[0] if line.strip() else ""
        if op == "OpFunction":
            inside = True
        elif op == "OpFunctionEnd":
            inside = False
        elif inside and op.startswith("Op") and op != "OpLabel":
            count += 1
    return count


def data_bytes(layout, probes: int, blended: bool) -> int:
    """Unique data bytes a pixel reads: coefficients and light rows per probe, 4 DFG texels (RG32F), cells
    (version 3: the light rows of the records, not the source table's 16 bytes a source drawn)."""
    size = 2 if layout.dtype == "float16" else 4
    per_probe = 3 * layout.triplets * size + layout.lights * layout.row_bytes
    return probes * per_probe + 4 * 8 + (8 * 4 if blended else 0)


def texture_bytes(layout, slots: int) -> int:
    """Texel bytes a pixel reads from a volume texture: 8 texels a trilinear fetch (its S coefficient slices
    and K light slots), two texels a slot light (the slot's source, hi and lo), 4 DFG texels (RG32F)."""
    size = 2 if layout.dtype == "float16" else 4
    return 8 * 4 * size * (coefficient_slices(layout.triplets) + slots) + 2 * 4 * size * slots + 4 * 8


def measure(runner: Runner, bundle: Path, decoders, repeats: int, generic: str | None = None) -> dict:
    """Each decoder's 1- and 8-probe kernels and the split-sum lookups, timed interleaved in one set of rounds."""
    runner.bind(bundle)
    null_spirv = spirv_instructions(source(*NULL_KERNEL, version=450))
    kernels_of = {name: kernels(bundle, name, generic) for name in decoders}
    names = [("-", f"ss{p}") for p in (1, 8)] + [(d, k) for d in decoders for k in ("she1", "she8", "she8tex")
                                                 if k in kernels_of[d]]
    libs = {("-", f"ss{p}"): SPLIT_SUM_KERNELS[f"ss{p}"] for p in (1, 8)}
    libs.update({(d, k): kernels_of[d][k] for d in decoders for k in ("she1", "she8", "she8tex") if k in kernels_of[d]})
    ns = dict(zip(names, runner.time([source(*libs[key]) for key in names], repeats)))
    out = {}
    for decoder, kind in names:
        probes = "8t" if kind == "she8tex" else kind[-1]
        lib, ev = libs[(decoder, kind)]
        spirv = spirv_instructions(source(lib, ev, version=450))
        entry = {"ns": ns[(decoder, kind)], "x_split_sum": ns[(decoder, kind)] / ns[("-", f"ss{probes[0]}")],
                 "spirv": None if spirv is None else spirv - null_spirv}
        if decoder == "-":
            entry |= {"bytes": int(probes) * 2 * 8 * 8 + 4 * 4, "ggx": 0.0, "lights": 0.0}
        else:
            _, layout, record, cell = kernels_of[decoder]["_meta"]
            brdf, lights = runner.counts(source(lib, ev, count=True))
            entry |= {"bytes": texture_bytes(layout, kernels_of[decoder]["_meta"][0]["volumes"][0]["texture"]["lightSlots"])
                      if probes == "8t" else data_bytes(layout, int(probes), probes == "8"), "ggx": brdf, "lights": lights}
            out.setdefault(decoder, {"layout": {"stride": layout.stride, "triplets": layout.triplets,
                                                "lights": layout.lights}, "record": record, "cell": list(cell)})
        out.setdefault(decoder, {})[probes] = entry
    return out


def print_table(results: dict) -> None:
    print("| variant | decoder | ns/px 1 | x ss | ns/px 8 | x ss | ns/px 8, texture | x ss | bytes/px 1 | bytes/px 8 "
          "| bytes/px 8, texture | GGX/px 1 | GGX/px 8 | GGX/px 8, texture | lights/px 8 | lights/px 8, texture | SPIR-V 1 "
          "| SPIR-V 8 | SPIR-V 8, texture |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for variant, rows in results.items():
        for decoder, row in rows.items():
            decoder = "split-sum lookup (same rounds)" if decoder == "-" else decoder
            a, b = row["1"], row["8"]
            t = row.get("8t")
            tex = ((f"{t['ns']:,.0f} | {t['x_split_sum']:.1f}", str(t["bytes"]), str(t["spirv"]), f"{t['ggx']:.1f}",
                    f"{t['lights']:.1f}") if t else ("- | -", "-", "-", "-", "-"))
            print(f"| {variant} | {decoder} | {a['ns']:,.0f} | {a['x_split_sum']:.1f} | {b['ns']:,.0f} | "
                  f"{b['x_split_sum']:.1f} | {tex[0]} | {a['bytes']} | {b['bytes']} | {tex[1]} | {a['ggx']:.1f} | "
                  f"{b['ggx']:.1f} | {tex[3]} | {b['lights']:.1f} | {tex[4]} | {a['spirv']} | {b['spirv']} | {tex[2]} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed dispatches per kernel (median)")
    ap.add_argument("--capture-size", type=int, default=32, help="cube face of the bake's captures")
    ap.add_argument("--decoders", default="generic,specialised", help="comma-separated: generic, specialised, "
                    "specialised-no-loads (the specialised decoder with its coefficient loads replaced by arithmetic: "
                    "what the loads cost on this rasteriser)")
    ap.add_argument("--variants", default="", help="semicolon-separated subset of the variant names (default: all)")
    ap.add_argument("--generic", help="time this file as the generic decoder (e.g. an older shexp.glsl; default: "
                    "the package's)")
    ap.add_argument("--per-probe-lights", action="store_true", help="also time each variant exported with per-probe "
                    "light rows (layout version 2, each blended probe's lights drawn) beside the shared light table")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    decoders = [d for d in args.decoders.split(",") if d]
    if not set(decoders) <= {"generic", "specialised", "specialised-no-loads"} or args.repeats < 1:
        print("usage: --decoders takes generic, specialised and/or specialised-no-loads; --repeats >= 1",
              file=sys.stderr)
        return 2
    register_plugins()
    generic = Path(args.generic).read_text() if args.generic else None
    runner = Runner()
    results = {}
    chosen = variants()
    if args.variants:
        asked = [name.strip() for name in args.variants.split(";") if name.strip()]
        unknown = [name for name in asked if name not in chosen]
        if unknown:
            print(f"bench_shader: unknown --variants {unknown}; the variants are {list(chosen)} (separated by ';')",
                  file=sys.stderr)
            return 2
        chosen = {k: v for k, v in chosen.items() if k in asked}
    with tempfile.TemporaryDirectory(prefix="bench_shader_") as tmp:
        for k, (name, options) in enumerate(chosen.items()):
            folder = Path(tmp) / f"v{k}"
            bundle = bake_variant(folder, options, args.capture_size, args.per_probe_lights)
            results[name] = measure(runner, bundle, decoders, args.repeats, generic)
            if args.per_probe_lights and (folder / "engine_per_probe").is_dir():
                results[f"{name} (per-probe lights, version 2)"] = measure(runner, folder / "engine_per_probe", decoders,
                                                                           args.repeats, generic)
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        print(f"llvmpipe, LP_NUM_THREADS={os.environ['LP_NUM_THREADS']}, {PIXELS} pixels, median of {args.repeats}")
        print_table(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
