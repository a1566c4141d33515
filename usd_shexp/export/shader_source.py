"""The specialised GLSL decoder: ``shexp.glsl`` written for one probe buffer's layout (docs/engine.md).

:func:`specialised_shader` returns the text ``usd-shexp export`` writes as
``shexp.glsl``: the buffer's model (degrees, flags, scalar type, stride,
light layout, alpha range, attenuation, P's lobe) as ``SHEXP_FIXED_*``
constants, then the generic decoder ``usd_shexp/shaders/shexp.glsl`` (whose
header accessors become those constants under ``SHEXP_SPECIALISED``), then
``shexp_evaluate_blend`` and ``shexp_evaluate`` as straight-line code: the
spherical harmonics by the normalised associated-Legendre recurrence of the
generic decoder with its constants folded in Python, the band attenuation
``g_l = exp(-l (l+1) c alpha)`` as ``q^(l (l+1) / 2)`` of one
``q = exp(-2 c alpha)`` per sum, and per blended probe the coefficient block
read once as whole 16-byte words (``uvec4``, the record's block being
16-aligned), each coefficient multiplied in at its
combined basis value; P's alpha terms share P's basis (``p_i + phi p^(1)_i +
phi^2 p^(2)_i``), Q's alpha term Q's.  The maths is the generic decoder's
(and ``ShExpProbe.evaluate``'s), the entry points' names and signatures too.
:func:`generic_shader` is the generic decoder's text, which reads every
model value from the header and decodes any buffer (tools use it).
"""

from __future__ import annotations

import math

from usd_shexp.export import SHADER_PATH
from usd_shexp.export.probe_buffer import RECORD_HEAD_BYTES, SCALAR_TYPES, BufferLayout
from usd_shexp.export.volume_texture import coefficient_slices

_SQRT2 = math.sqrt(2.0)
_Y00 = 1.0 / math.sqrt(4.0 * math.pi)


def generic_shader() -> str:
    """The generic decoder (every model value read from the buffer's header)."""
    return SHADER_PATH.read_text()


def _f(x: float) -> str:
    """A GLSL float literal of ``x`` (float32 values print exactly)."""
    return f"{float(x)!r}" if math.isfinite(x) else "0.0"


def _basis(name: str, d: str, degree: int, first: int, alpha: str, c: float) -> list[str]:
    """Statements defining ``float {name}{i}`` = ``g_l(alpha; c) Y_i(d)`` for ``first <= i < (degree+1)^2``."""
    out = [f"    float {name}_q = exp({_f(-2.0 * c)} * {alpha});"] if c != 0.0 else []
    g = {0: "1.0"}
    for band in range(1, degree + 1):
        out.append(f"    float {name}_q{band} = {name}_q{band - 1} * {name}_q;" if band > 1 else f"    float {name}_q1 = {name}_q;")
        out.append(f"    float {name}_g{band} = {'' if band == 1 else f'{name}_g{band - 1} * '}{name}_q{band};")
        g[band] = f"{name}_g{band}"
    if c == 0.0:
        out = []
        g = {band: "1.0" for band in range(degree + 1)}
    ymm = _Y00
    for m in range(degree + 1):
        if m == 1:
            out.append(f"    float {name}_c1 = {d}.x, {name}_s1 = {d}.y;")
        elif m > 1:
            out.append(f"    float {name}_c{m} = {name}_c{m - 1} * {d}.x - {name}_s{m - 1} * {d}.y;")
            out.append(f"    float {name}_s{m} = {name}_c{m - 1} * {d}.y + {name}_s{m - 1} * {d}.x;")
        if m > 0:
            ymm *= math.sqrt((2 * m + 1) / (2 * m))
        prev, cur = None, _f(ymm)
        for band in range(m, degree + 1):
            if band > m:
                a = math.sqrt((4 * band * band - 1) / (band * band - m * m))
                b = math.sqrt(((band - 1) ** 2 - m * m) / (4 * (band - 1) ** 2 - 1))
                expr = f"{_f(a)} * ({d}.z * {cur})" if prev is None else f"{_f(a)} * ({d}.z * {cur} - {_f(b)} * {prev})"
                out.append(f"    float {name}_b{band}_{m} = {expr};")
                prev, cur = cur, f"{name}_b{band}_{m}"
            centre = band * band + band
            if m == 0 and centre >= first:
                out.append(f"    float {name}{centre} = {g[band]} * {cur};")
            elif m > 0:
                out.append(f"    float {name}{centre + m} = {_f(_SQRT2)} * {g[band]} * {cur} * {name}_c{m};")
                out.append(f"    float {name}{centre - m} = {_f(_SQRT2)} * {g[band]} * {cur} * {name}_s{m};")
    return out


def _blocks(layout: BufferLayout) -> dict[str, int]:
    """Triplet offsets of the record's coefficient blocks."""
    n_p, n_q = (layout.p_degree + 1) ** 2, (layout.q_degree + 1) ** 2 - 1
    n_t = (layout.t_degree + 1) ** 2 if layout.t_degree >= 0 else 0
    offsets = {"q": n_p, "t": n_p + n_q, "a1": n_p + n_q + n_t}
    degrees = list(layout.p_alpha_degrees) + [-1] * (2 - len(layout.p_alpha_degrees))
    offsets["a2"] = offsets["a1"] + ((degrees[0] + 1) ** 2 if degrees[0] >= 0 else 0)
    offsets["qa"] = offsets["a2"] + ((degrees[1] + 1) ** 2 if degrees[1] >= 0 else 0)
    return offsets


class _Record:
    """Code that reads one record's coefficient block as whole 16-byte words (``uvec4``), each once."""

    def __init__(self, layout: BufferLayout):
        self.half = layout.dtype == "float16"
        self.lines: list[str] = []
        self.quads: set[int] = set()
        self.words: set[int] = set()

    def word(self, w: int) -> str:
        q, comp = divmod(w, 4)
        if q not in self.quads:
            self.quads.add(q)
            self.lines.append(f"        uvec4 c{q} = shexp_quads[base + {q}u];")
        if w not in self.words:
            self.words.add(w)
            value = f"unpackHalf2x16(c{q}.{'xyzw'[comp]})" if self.half else f"uintBitsToFloat(c{q}.{'xyzw'[comp]})"
            self.lines.append(f"        {'vec2' if self.half else 'float'} w{w} = {value};")
        return f"w{w}"

    def triplet(self, j: int) -> str:
        if self.half:  # halves 3j .. 3j + 2; .x of a word is its lower address
            return "vec3(" + ", ".join(f"{self.word(h // 2)}.{'xy'[h % 2]}" for h in range(3 * j, 3 * j + 3)) + ")"
        return "vec3(" + ", ".join(self.word(w) for w in range(3 * j, 3 * j + 3)) + ")"


class _Texels:
    """Code that fetches a volume texture's coefficient slices (module ``volume_texture``), each once: value
    ``v`` of the flattened block is component ``v % 4`` of slice ``v // 4``."""

    def __init__(self):
        self.lines: list[str] = []
        self.slices: set[int] = set()

    def value(self, v: int) -> str:
        s, comp = divmod(v, 4)
        if s not in self.slices:
            self.slices.add(s)
            self.lines.append(f"        vec4 t{s} = texture(shexp_volume_texture, vec3(uv, (z0 + {float(s)!r} * nz) * inv_depth));")
        return f"t{s}.{'xyzw'[comp]}"

    def triplet(self, j: int) -> str:
        return "vec3(" + ", ".join(self.value(3 * j + c) for c in range(3)) + ")"


def _probe_sums(layout: BufferLayout, reader=None) -> list[str]:
    """Statements adding one probe's (record ``rec``, weight ``w``) log PQ and log T to ``log_pq``, ``log_t``;
    with a :class:`_Texels` ``reader`` the blended values of a volume texture's fetches instead."""
    off = _blocks(layout)
    l1, l2 = (list(layout.p_alpha_degrees) + [-1, -1])[:2]
    n_p, n1, n2 = (layout.p_degree + 1) ** 2, (l1 + 1) ** 2 if l1 >= 0 else 0, (l2 + 1) ** 2 if l2 >= 0 else 0
    n_q, n_qa = (layout.q_degree + 1) ** 2, (layout.q_alpha_degree + 1) ** 2 if layout.q_alpha_degree >= 1 else 0
    rec = reader or _Record(layout)
    sums = ["        vec3 acc = vec3(0.0);"]
    for i in range(max(n_p, n1, n2)):
        terms = ([rec.triplet(i)] if i < n_p else [])
        terms += [f"phi * {rec.triplet(off['a1'] + i)}"] if i < n1 else []
        terms += [f"phi2 * {rec.triplet(off['a2'] + i)}"] if i < n2 else []
        sums.append(f"        acc += yp{i} * ({' + '.join(terms)});")
    for i in range(1, max(n_q, n_qa)):
        terms = ([rec.triplet(off["q"] + i - 1)] if i < n_q else [])
        terms += [f"phi * {rec.triplet(off['qa'] + i - 1)}"] if i < n_qa else []
        sums.append(f"        acc += yq{i} * ({' + '.join(terms)});")
    sums.append("        log_pq += w * acc;")
    if layout.t_degree >= 0:
        sums.append("        acc = vec3(0.0);")
        for i in range((layout.t_degree + 1) ** 2):
            sums.append(f"        acc += yt{i} * {rec.triplet(off['t'] + i)};")
        sums.append("        log_t += w * acc;")
    if reader is not None:
        return reader.lines + sums
    base = [f"        uint base = {(layout.header_bytes + RECORD_HEAD_BYTES) // 16}u + rec * {layout.stride // 16}u;"]
    return base + sorted(rec.lines, key=lambda line: not line.lstrip().startswith("uvec4")) + sums


def _pow(x: str, e: float) -> str:
    return x if e == 1.0 else f"({x} * {x})" if e == 2.0 else f"pow({x}, {_f(e)})"


def _frame(layout: BufferLayout) -> list[str]:
    """Statements of the per-pixel frame: clamped alpha, n.v, r, h, P's lobe d and alpha_p, phi, the bases."""
    lo, hi = layout.alpha_range
    c_p, c_q, c_t = layout.attenuation
    kappa, e, beta, f = layout.p_lobe
    lines = [f"    alpha = clamp(alpha, {_f(lo)}, {_f(hi)});",
             "    float nv = clamp(dot(n, v), 0.0, 1.0);",
             "    vec3 r = normalize(2.0 * nv * n - v);",
             "    vec3 h = normalize(n + r);",
             "    float grazing = max(1.0 - nv, 1e-30);"]
    if layout.has_lobe:
        lines += [f"    float lean = {_f(kappa)} * sqrt(alpha) * {_pow('grazing', e)};",
                  "    vec3 d = normalize((1.0 - lean) * r + lean * n);",
                  f"    float alpha_p = alpha * (1.0 - {_f(beta)} * {_pow('grazing', f)});"]
    else:
        lines += ["    vec3 d = r;", "    float alpha_p = alpha;"]
    lines += [f"    float phi = (2.0 * alpha - {_f(lo + hi)}) / {_f(hi - lo)}, phi2 = phi * phi;"]
    top_p = max([layout.p_degree] + list(layout.p_alpha_degrees))
    lines += _basis("yp", "d", top_p, 0, "alpha_p", c_p)
    lines += _basis("yq", "h", max(layout.q_degree, layout.q_alpha_degree), 1, "alpha", c_q)
    if layout.t_degree >= 0:
        lines += _basis("yt", "r", layout.t_degree, 0, "alpha", c_t)
    lines += ["    vec3 log_pq = vec3(0.0), log_t = vec3(0.0);"]
    return lines


def _finish(layout: BufferLayout, lights: str) -> list[str]:
    tail = "exp(min(log_t, vec3(80.0)))" if layout.t_degree >= 0 else "vec3(1.0)"
    out = ["    vec3 pq = exp(min(log_pq, vec3(80.0)));",
           "    vec2 ab = shexp_dfg_lookup(nv, alpha);",
           f"    vec3 e0 = (ab.x + ab.y) * pq, e1 = ab.y * pq * {tail};"]
    if layout.lights:
        out += [lights]
    return out + ["    return f0 * e0 + (vec3(1.0) - f0) * e1;", "}"]


def _light_loop(record: str, weight: str, indent: str) -> str:
    return (f"{indent}for (uint j = 0u; j < SHEXP_FIXED_LIGHTS; ++j) {{\n"
            f"{indent}    vec3 l, power;\n{indent}    float angle;\n"
            f"{indent}    shexp_light({record}, j, l, power, angle);\n"
            f"{indent}    if (!(dot(l, l) > 0.0)) break;  // padding: the rows after a zero row are zero too\n"
            f"{indent}    shexp_disc_light_add(l, power, angle, {weight}, n, v, nv, alpha, e0, e1);\n{indent}}}")


_QUADS = ("// The probe buffer again, as 16-byte words: a record's coefficient block starts 16-aligned (header 64, 80,\n"
          "// 96 or 112 bytes, record head 16, stride a multiple of 16), so it is read as whole uvec4s.\n"
          "layout(std430, binding = SHEXP_PROBE_BINDING) readonly buffer ShexpProbeQuads { uvec4 shexp_quads[]; };\n")


_VOLUME_HEAD = """
// -- volume textures (docs/engine.md, "Volume textures") ------------------------
// One volume's coefficients and light powers as an RGBA 3D texture (probes.json volumes[v].texture), bound
// to SHEXP_VOLUME_UNIT with linear filtering and clamp-to-edge: the sampler blends the 8 corners.
#ifndef SHEXP_VOLUME_UNIT
#define SHEXP_VOLUME_UNIT 1
#endif
layout(binding = SHEXP_VOLUME_UNIT) uniform sampler3D shexp_volume_texture;
// origin, spacing, dims: the manifest's volumes[v]; lights: volumes[v].texture.lightSlots (K).
struct ShexpVolumeTexture { vec3 origin; vec3 spacing; ivec3 dims; int lights; };

// E at world point x from the bound volume texture: the log-space blend of the volume's present corners
// (x clamped into its grid, as shexp_blend_add_volume) and their lights blended linearly, each source once
// (the blend cell's sources, one a light slot, read from the texture: no buffer is read).
vec3 shexp_evaluate_volume_texture(ShexpVolumeTexture vt, vec3 x, vec3 n, vec3 v, float alpha, vec3 f0) {
    vec3 g = clamp((x - vt.origin) / vt.spacing, vec3(0.0), vec3(vt.dims - 1));
    vec2 uv = (g.xy + 0.5) / vec2(vt.dims.xy);
    // a slice's layers: nz + 2, the grid's z layers between copies of its first and last, so that no rounding
    // of the coordinate past a slice's end reaches the next slice
    int lz = vt.dims.z + 2;
    float nz = float(lz), z0 = g.z + 1.5;
"""


def _volume_texture_function(layout: BufferLayout) -> list[str]:
    """``shexp_evaluate_volume_texture``: the specialised sums over one trilinear fetch per coefficient slice."""
    slices = coefficient_slices(layout.triplets)
    reader = _Texels()
    where = reader.value(3 * layout.triplets)  # the presence's slice, fetched first (and once)
    lines = [f"    float inv_depth = 1.0 / (nz * float({slices} + 3 * vt.lights));", *(x.strip().rjust(len(x.strip()) + 4) for x in reader.lines),
             f"    float present = {where};", "    if (!(present > 0.0)) return vec3(0.0);"]
    lines += _frame(layout)
    reader.lines = []
    lines += ["    {", "        float w = 1.0 / present;"] + _probe_sums(layout, reader) + ["    }"]
    light = ("    ivec3 cell = min(ivec3(floor(g)), max(vt.dims - 2, ivec3(0)));  // the blend cell's lower corner\n"
             "    for (int m = 0; m < vt.lights; ++m) {  // light slot m: RGB the blended power of the cell's source\n"
             f"        ivec3 at = ivec3(cell.xy, cell.z + 1 + lz * ({slices} + vt.lights + 2 * m));\n"
             "        vec4 src = texelFetch(shexp_volume_texture, at, 0);  // the cell's source in slot m: [d, angle] (hi)\n"
             "        if (!(dot(src.xyz, src.xyz) > 0.0)) continue;  // an unused slot\n"
             "        src += texelFetch(shexp_volume_texture, at + ivec3(0, 0, lz), 0);  // (lo)\n"
             f"        vec3 power = texture(shexp_volume_texture, vec3(uv, (z0 + float({slices} + m) * nz) * inv_depth)).rgb"
             " / present;\n"
             "        shexp_disc_light_add(src.xyz, power, src.w, 1.0, n, v, nv, alpha, e0, e1);\n    }")
    return lines + _finish(layout, light if layout.version == 3 else "")


def specialised_shader(layout: BufferLayout, point_lights: bool = True) -> str:
    """The decoder of buffers of ``layout`` (module docstring): the text of ``shexp.glsl``.

    ``point_lights``: whether the buffer holds point lights (angle 0); False leaves their branch out of
    the decoder (a point light's row then adds nothing), which a rasteriser that runs untaken branches
    (llvmpipe) pays for at every light.
    """
    off_words = layout.light_offset if layout.lights else 0
    l1, l2 = (list(layout.p_alpha_degrees) + [-1, -1])[:2]
    defines = {
        "SHEXP_SPECIALISED": "1", "SHEXP_FIXED_VERSION": f"{layout.version}u",
        "SHEXP_FIXED_SCALAR": f"{SCALAR_TYPES[layout.dtype]}u", "SHEXP_FIXED_STRIDE": f"{layout.stride}u",
        "SHEXP_FIXED_FIRST": f"{layout.header_bytes}u", "SHEXP_FIXED_FLAGS": f"{layout.flags}u",
        "SHEXP_FIXED_LP": str(layout.p_degree), "SHEXP_FIXED_LQ": str(layout.q_degree),
        "SHEXP_FIXED_LT": str(layout.t_degree), "SHEXP_FIXED_L1": str(l1), "SHEXP_FIXED_L2": str(l2),
        "SHEXP_FIXED_LQA": str(layout.q_alpha_degree), "SHEXP_FIXED_LIGHTS": f"{layout.lights}u",
        "SHEXP_FIXED_LIGHT_OFFSET": f"{off_words}u", "SHEXP_FIXED_POINT_LIGHTS": "1" if point_lights else "0",
        "SHEXP_FIXED_ALPHA_MIN": _f(layout.alpha_range[0]), "SHEXP_FIXED_ALPHA_MAX": _f(layout.alpha_range[1]),
        "SHEXP_FIXED_C_P": _f(layout.attenuation[0]), "SHEXP_FIXED_C_Q": _f(layout.attenuation[1]),
        "SHEXP_FIXED_C_T": _f(layout.attenuation[2]),
        "SHEXP_FIXED_LOBE": "vec4(" + ", ".join(_f(c) for c in (layout.p_lobe if layout.has_lobe else (0, 1, 0, 1))) + ")",
    }
    head = ["// shexp.glsl: the decoder of ONE usd-shexp probe buffer (written by usd-shexp export).",
            f"// Its model: layout version {layout.version}, {layout.dtype}, Lp {layout.p_degree}, Lq {layout.q_degree}, "
            f"Lt {layout.t_degree}, P alpha degrees {list(layout.p_alpha_degrees)}, Q' {layout.q_alpha_degree},",
            f"// attenuation {list(layout.attenuation)}, P lobe {list(layout.p_lobe)}, alpha range "
            f"{list(layout.alpha_range)}, {layout.lights} {'shared-light' if layout.version == 3 else 'light'} rows a record, stride {layout.stride} bytes.",
            "// It decodes buffers of exactly this model; the generic decoder (usd_shexp/shaders/shexp.glsl in the",
            "// package) reads these values from any buffer's header.  Entry points and resources: docs/engine.md.",
            ""]
    head += [f"#define {k} {v}" for k, v in defines.items()] + [""]
    body = [_QUADS,
            "// E for a blend of probes (weights normalised here); the model of the generic decoder, with this buffer's",
            "// constants.  SHE blends in log space, the probe lights linearly.",
            "vec3 shexp_evaluate_blend(ShexpBlend b, vec3 n, vec3 v, float alpha, vec3 f0) {",
            "    float total = shexp_blend_total(b);",
            "    if (!(total > 0.0)) return vec3(0.0);"]
    body += _frame(layout)
    body += ["    for (int k = 0; k < b.count; ++k) {", "        uint rec = b.record[k];",
             "        float w = b.weight[k] / total;"] + _probe_sums(layout) + ["    }"]
    shared = layout.version == 3
    body += _finish(layout, "    shexp_shared_lights_add(b, 1.0 / total, n, v, nv, alpha, e0, e1);" if shared else
                    "    for (int k = 0; k < b.count; ++k) {\n" + _light_loop("b.record[k]", "b.weight[k] / total", "        ")
                    + "\n    }")
    body += ["", "// E for one probe record.", "vec3 shexp_evaluate(uint record, vec3 n, vec3 v, float alpha, vec3 f0) {"]
    body += _frame(layout)
    body += ["    {", "        uint rec = record;", "        float w = 1.0;"] + _probe_sums(layout) + ["    }"]
    body += _finish(layout, "    shexp_record_shared_lights_add(record, 1.0, n, v, nv, alpha, e0, e1);" if shared else
                    _light_loop("record", "1.0", "    "))
    if layout.version == 3 or not layout.lights:  # volume textures carry shared lights only (no version 2)
        body += [_VOLUME_HEAD.rstrip("\n")] + _volume_texture_function(layout)
    return "\n".join(head) + "\n" + generic_shader() + "\n" + "\n".join(body) + "\n"


__all__ = ["specialised_shader", "generic_shader"]
