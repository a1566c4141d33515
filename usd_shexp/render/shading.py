"""The two shading passes over the G-buffer: SHE through the exported decoder, and split-sum (pxr-free).

Both are full-screen fragment programs: ``shexp.glsl`` as the export bundle
ships it, then a small glue (:data:`GLUE`) that reads the G-buffer, the
pixel's material (``F0``, GGX ``alpha``) and forms the blend the decoder
documents (docs/engine.md, "Influence and blending"):
``shexp_blend_at(x, 0, authored, volume, ...)``, the authored probes by
influence weight, the volume filling in.  A bundle with several volumes
uses, per pixel, the volume whose grid box is nearest to ``x`` (the one
containing it).  Then

* SHE: ``shexp_evaluate_blend`` (log-space blend of the coefficients, the
  probe lights linearly); where the pixel's blend is its volume's alone (no
  authored probe has influence there, a corner of its cell holds a probe)
  and the bundle has that volume's texture, ``shexp_evaluate_volume_texture``
  instead, the path an engine takes for volumes (docs/engine.md, "Volume
  textures": the same blend, the sampler doing it), one draw per textured
  volume (its texture bound to unit 4), the first also drawing every
  other pixel;
* split-sum: the same blend's records and weights, each record's
  prefiltered cube chain read along ``r = 2 (n.v) n - v`` at
  ``lod = sqrt(alpha) (M - 1)`` (seamless trilinear, RGBA16F) and blended
  LINEARLY, times ``F0 A + B`` from the decoder's ``shexp_dfg_lookup``.

The split-sum glue reads ``ShexpBlend``'s ``count``, ``record[]`` and
``weight[]``, the decoder's blend as it hands it to ``shexp_evaluate_blend``;
nothing else of the decoder's internals.  Bindings: the probe buffer and
the volume cells are SSBOs 0 and 1, the materials SSBO 2 (``vec4(F0, alpha)``
per scene material), the DFG table unit 0, the G-buffer units 1 and 2, the
split-sum chains (:class:`usd_shexp.render.gl.CubeArray`) unit 3, a volume texture unit 4.
Outputs are ``(H, W, 3)`` float32 linear RGB, row 0 the top of the frame,
zero where nothing is covered.
"""

from __future__ import annotations

import json
import os

import numpy as np

from usd_shexp.render.gl import timed

#: Volumes a frame's glue can choose from.
MAX_VOLUMES = 8

VERTEX = """#version 430
void main() {
    vec2 p = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    gl_Position = vec4(p, 0.0, 1.0);
}
"""

HEADER = ("#version 430\n#define SHEXP_PROBE_BINDING 0\n#define SHEXP_CELL_BINDING 1\n#define SHEXP_DFG_UNIT 0\n"
          "#define SHEXP_VOLUME_UNIT 4\n")

GLUE = """
#define RENDER_MAX_VOLUMES %d
layout(binding = 1) uniform sampler2D g_position;
layout(binding = 2) uniform sampler2D g_normal;
layout(std430, binding = 2) readonly buffer RenderMaterials { vec4 render_materials[]; };
uniform vec3 camera_position;
uniform uint authored_count;
uniform int volume_count;
uniform vec3 volume_origin[RENDER_MAX_VOLUMES];
uniform vec3 volume_spacing[RENDER_MAX_VOLUMES];
uniform ivec3 volume_dims[RENDER_MAX_VOLUMES];
uniform int volume_offset[RENDER_MAX_VOLUMES];
out vec4 colour;

int render_volume(vec3 x) {  // the volume whose grid box is nearest to x (0 without volumes)
    int best = 0;
    float best_d = 3.4e38;
    for (int i = 0; i < volume_count; ++i) {
        vec3 hi = volume_origin[i] + volume_spacing[i] * vec3(volume_dims[i] - ivec3(1));
        vec3 d = max(max(volume_origin[i] - x, x - hi), vec3(0.0));
        if (dot(d, d) < best_d) { best_d = dot(d, d); best = i; }
    }
    return best;
}

ShexpVolume render_volume_at(int i) {
    return ShexpVolume(volume_origin[i], volume_spacing[i], volume_dims[i], volume_offset[i]);
}

ShexpBlend render_blend(vec3 x) {
    return shexp_blend_at(x, 0u, authored_count, render_volume_at(render_volume(x)), volume_count > 0);
}

// Whether x's blend is volume i's alone: no authored probe has influence at x and a corner of x's cell holds a
// probe (shexp_blend_at's composition then is the volume's renormalised corner blend).
bool render_volume_only(vec3 x, int i) {
    if (i >= volume_count) return false;
    for (uint k = 0u; k < authored_count; ++k) {
        if (shexp_influence_weight(k, x) > 0.0) return false;
    }
    ShexpBlend b = shexp_blend_empty();
    return shexp_blend_add_volume(b, render_volume_at(i), x, 1.0);
}

bool render_pixel(out vec3 x, out vec3 n, out vec3 v, out vec3 f0, out float alpha) {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 a = texelFetch(g_position, p, 0);
    if (a.w < 0.5) return false;
    vec4 b = texelFetch(g_normal, p, 0);
    vec4 m = render_materials[int(b.w + 0.5)];
    x = a.xyz;
    n = normalize(b.xyz);
    v = normalize(camera_position - x);
    f0 = m.rgb;
    alpha = m.a;
    return true;
}
""" % MAX_VOLUMES

SHE_MAIN = """
void main() {
    vec3 x, n, v, f0;
    float alpha;
    if (!render_pixel(x, n, v, f0, alpha)) { colour = vec4(0.0); return; }
    colour = vec4(shexp_evaluate_blend(render_blend(x), n, v, alpha, f0), 1.0);
}
"""

#: The SHE pass of a bundle with volume textures: draw d binds the texture of volume ``texture_volume``
#: (``texture_slots`` its light slots); ``texture_mask`` bit i: volume i has a texture.
SHE_TEXTURE_MAIN = """
uniform int texture_volume;
uniform int texture_slots;
uniform int texture_mask;
uniform bool texture_first_draw;
void main() {
    vec3 x, n, v, f0;
    float alpha;
    if (!render_pixel(x, n, v, f0, alpha)) {
        if (!texture_first_draw) discard;
        colour = vec4(0.0);
        return;
    }
    int vol = render_volume(x);
    bool textured = volume_count > 0 && ((texture_mask >> vol) & 1) != 0 && render_volume_only(x, vol);
    if (textured && vol == texture_volume) {
        ShexpVolumeTexture vt = ShexpVolumeTexture(volume_origin[vol], volume_spacing[vol], volume_dims[vol],
                                                   texture_slots);
        colour = vec4(shexp_evaluate_volume_texture(vt, x, n, v, alpha, f0), 1.0);
    } else if (texture_first_draw && !textured) {
        colour = vec4(shexp_evaluate_blend(render_blend(x), n, v, alpha, f0), 1.0);
    } else {
        discard;  // another draw's pixel
    }
}
"""

SPLITSUM_MAIN = """
layout(binding = 3) uniform samplerCubeArray splitsum_chains;
uniform float splitsum_levels;
void main() {
    vec3 x, n, v, f0;
    float alpha;
    if (!render_pixel(x, n, v, f0, alpha)) { colour = vec4(0.0); return; }
    ShexpBlend b = render_blend(x);
    float nv = clamp(dot(n, v), 0.0, 1.0);
    vec3 r = normalize(2.0 * nv * n - v);
    float lod = sqrt(clamp(alpha, 0.0, 1.0)) * (splitsum_levels - 1.0);
    vec3 pref = vec3(0.0);
    float total = 0.0;
    for (int i = 0; i < b.count; ++i) {
        pref += b.weight[i] * textureLod(splitsum_chains, vec4(r, float(b.record[i])), lod).rgb;
        total += b.weight[i];
    }
    vec2 ab = shexp_dfg_lookup(nv, alpha);
    colour = vec4(total > 0.0 ? pref / total * (f0 * ab.x + ab.y) : vec3(0.0), 1.0);
}
"""


class Bundle:
    """An export bundle (docs/engine.md) as the shading passes read it: the manifest, the buffer's bytes,
    the DFG table ``(N, N, 2)`` float32, the decoder's source and ``textures``, ``{volume index: (size,
    format, light slots, texel bytes)}`` of the volume textures it has, all from the folder's files."""

    def __init__(self, folder: str):
        with open(os.path.join(folder, "probes.json"), encoding="utf-8") as fh:
            self.manifest = json.load(fh)
        with open(os.path.join(folder, self.manifest["binary"]), "rb") as fh:
            self.buffer = fh.read()
        with open(os.path.join(folder, self.manifest["shader"]), encoding="utf-8") as fh:
            self.decoder = fh.read()
        size = int(self.manifest["dfg"]["size"])
        self.dfg = np.fromfile(os.path.join(folder, self.manifest["dfg"]["raw"]), "<f4").reshape(size, size, 2)
        self.textures = {}
        for k, vol in enumerate(self.manifest["volumes"]):
            tex = vol.get("texture")
            if tex and "shexp_evaluate_volume_texture" in self.decoder:
                with open(os.path.join(folder, tex["file"]), "rb") as fh:
                    self.textures[k] = (tuple(tex["size"]), tex["format"], tex["lightSlots"], fh.read())
        cells = [c for v in self.manifest["volumes"] for c in v["cells"]]
        self.cells = np.asarray(cells or [-1], np.int32)
        if len(self.manifest["volumes"]) > MAX_VOLUMES:
            raise ValueError(f"the bundle has {len(self.manifest['volumes'])} probe volumes; a frame blends at most "
                             f"{MAX_VOLUMES}")

    @property
    def positions(self) -> np.ndarray:
        """``(K, 3)`` record positions, stage frame."""
        return np.array([r["position"] for r in self.manifest["records"]], np.float64)

    @property
    def alpha_range(self) -> tuple[float, float]:
        lo, hi = self.manifest["alphaRange"]
        return float(lo), float(hi)


class Shading:
    """The bundle on the GL context and the two programs; :meth:`she` and :meth:`splitsum` shade a G-buffer.

    ``volume_textures``: False shades every pixel through the buffer (``shexp_evaluate_blend``), as
    bundles without textures are.
    """

    def __init__(self, ctx, bundle: Bundle, materials: np.ndarray, volume_textures: bool = True):
        import moderngl

        self.ctx, self.bundle = ctx, bundle
        self._objects = []
        self.probes = self._keep(ctx.buffer(bundle.buffer))
        self.cells = self._keep(ctx.buffer(bundle.cells.astype("<i4").tobytes()))
        self.materials = self._keep(ctx.buffer(np.ascontiguousarray(materials, "<f4").tobytes()))
        size = bundle.dfg.shape[0]
        self.dfg = self._keep(ctx.texture((size, size), 2, bundle.dfg.astype("<f4").tobytes(), dtype="f4"))
        self.dfg.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.volume_textures = {}
        for k, (size, fmt, slots, data) in (bundle.textures.items() if volume_textures else ()):
            tex = self._keep(ctx.texture3d(size, 4, data, dtype="f2" if fmt == "RGBA16F" else "f4"))
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
            tex.repeat_x = tex.repeat_y = tex.repeat_z = False
            self.volume_textures[k] = (tex, slots)
        source = HEADER + bundle.decoder + GLUE
        she = SHE_TEXTURE_MAIN if self.volume_textures else SHE_MAIN
        self.programs = {name: self._keep(ctx.program(vertex_shader=VERTEX, fragment_shader=source + main))
                         for name, main in (("she", she), ("splitsum", SPLITSUM_MAIN))}
        self.vaos = {name: self._keep(ctx.vertex_array(p, [])) for name, p in self.programs.items()}

    def _keep(self, obj):
        self._objects.append(obj)
        return obj

    def _uniforms(self, program, camera) -> None:
        vols = self.bundle.manifest["volumes"]
        pad = MAX_VOLUMES - len(vols)
        program["camera_position"].value = tuple(float(x) for x in camera.position)
        program["authored_count"].value = int(self.bundle.manifest["authored"]["count"])
        program["volume_count"].value = len(vols)
        for name, key, empty in (("volume_origin", "origin", (0.0, 0.0, 0.0)),
                                 ("volume_spacing", "spacing", (1.0, 1.0, 1.0)),
                                 ("volume_dims", "dims", (1, 1, 1)), ("volume_offset", "cellOffset", 0)):
            if name in program:
                values = [tuple(v[key]) if isinstance(v[key], list) else v[key] for v in vols] + [empty] * pad
                program[name].value = values

    def _pass(self, name: str, gbuffer, camera, repeats: int, before=None) -> tuple[np.ndarray, list[float]]:
        w, h = camera.size
        target = self.ctx.texture((w, h), 4, dtype="f4")
        fbo = self.ctx.framebuffer(color_attachments=[target])
        program = self.programs[name]
        self._uniforms(program, camera)
        if before:
            before(program)

        def draw():
            fbo.use()
            fbo.clear(0.0, 0.0, 0.0, 0.0)
            for binding, buf in enumerate((self.probes, self.cells, self.materials)):
                buf.bind_to_storage_buffer(binding)
            self.dfg.use(location=0)
            gbuffer.position_texture.use(location=1)
            gbuffer.normal_texture.use(location=2)
            if before:
                before(None)
            draws = list(self.volume_textures.items()) if name == "she" and self.volume_textures else [None]
            for k, draw_with in enumerate(draws):
                if draw_with is not None:  # the texture of volume draw_with[0], and which pixels take it
                    volume, (tex, slots) = draw_with
                    tex.use(location=4)
                    program["texture_volume"].value, program["texture_slots"].value = volume, slots
                    program["texture_mask"].value = sum(1 << v for v in self.volume_textures)
                    program["texture_first_draw"].value = k == 0
                self.vaos[name].render(vertices=3)

        seconds = timed(self.ctx, draw, repeats)
        image = np.frombuffer(target.read(), np.float32).reshape(h, w, 4)[::-1, :, :3].copy()
        fbo.release()
        target.release()
        return image, seconds

    def she(self, gbuffer, camera, repeats: int = 1) -> tuple[np.ndarray, list[float]]:
        """The SHE frame ``(H, W, 3)`` and the pass's seconds for each of ``repeats`` draws."""
        return self._pass("she", gbuffer, camera, repeats)

    def splitsum(self, gbuffer, camera, chains, levels: int, repeats: int = 1) -> tuple[np.ndarray, list[float]]:
        """The split-sum frame from ``chains`` (a :class:`usd_shexp.render.gl.CubeArray` of ``levels`` levels,
        layer = record), and the pass's seconds."""

        def before(program):
            if program is not None:
                program["splitsum_levels"].value = float(levels)
            else:
                chains.bind(3)

        return self._pass("splitsum", gbuffer, camera, repeats, before)

    def release(self) -> None:
        for obj in reversed(self._objects):
            obj.release()


__all__ = ["Bundle", "Shading", "MAX_VOLUMES"]
