// shexp.glsl: reference decoder for usd-shexp probe buffers (layout versions 1, 2 and 3).
//
// Plain GLSL 4.30 functions; paste or #include them after your own #version
// line.  The file declares three resources (override the bindings by defining
// the macros before this file):
//
//   SHEXP_PROBE_BINDING (0): std430 buffer holding probes.shexp byte for byte
//   SHEXP_CELL_BINDING  (1): std430 buffer of int, every volume's "cells" array
//                            from probes.json, concatenated in manifest order
//   SHEXP_DFG_UNIT      (0): sampler2D of dfg.f32 / dfg.exr, RG32F, N x N,
//                            texel (i, j) = (A, B) at n.v = i/(N-1),
//                            sqrt(alpha) = j/(N-1)
//
// The model (docs/engine.md, docs/method.md), per colour channel:
//
//   r   = normalize(2 (n.v) n - v),  h_r = normalize(n + r)
//   g_l(alpha; c) = exp(-l (l+1) c alpha)
//   log PQ = sum_{i <  (Lp+1)^2} g_l(alpha; c_p) Y_i(r)   p_i
//          + sum_{1 <= i < (Lq+1)^2} g_l(alpha; c_q) Y_i(h_r) q_i
//          + sum_k phi^k sum_{i < (L_k+1)^2} g_l(alpha; c_p) Y_i(r) p^(k)_i   (alpha terms, flag bit 3)
//          + phi sum_{1 <= i < (L'+1)^2} g_l(alpha; c_q) Y_i(h_r) q'_i
//   phi    = (2 alpha - alpha_min - alpha_max) / (alpha_max - alpha_min)
//   T      = exp(sum_{i < (Lt+1)^2} g_l(alpha; c_t) Y_i(r) t_i)   (1 without a tail)
//   E0     = S PQ     + sum_j P_j x_j,              S = A + B from the DFG table
//   E1     = B PQ T   + sum_j P_j x_j (1 - l.h_j)^5
//   E      = F0 E0 + (1 - F0) E1
//
// with, for probe light j (flag bit 2: direction d_j toward the light,
// power P_j, angular diameter a_j), the GGX BRDF of a directional light,
// x = D(n.h) V(n.v, n.l) max(n.l, 0), h = normalize(v + l) (GGX D,
// height-correlated Smith V, alpha the same clamped alpha), for a disc its cosine
// integrated in closed form and D, V each averaged over 2 nodes (shexp_disc_light_add); a_j = 0:
// the point light l = d_j with P_j.  Cost: 2 GGX evaluations per disc light
// (1 per point light) per blended probe per pixel; with shared lights (version 3, flag bit 5) per distinct
// source of the blend per pixel (shexp_shared_lights_add: each source drawn once, its power blended).
//
// Y_i are the real spherical harmonics of usd-shexp (index i = l*l + l + m,
// polar axis +Z, no Condon-Shortley phase), evaluated by the normalised
// associated-Legendre recurrence, so any degree the header announces works.
//
// Blending: coefficients live in log space, so a weighted sum of coefficient
// vectors is a weighted *geometric* mean of the probes' radiance (PQ and T);
// the DFG factor does not depend on the probe.  Probe lights are radiance
// already (a linear term): each probe's light contribution is added with the
// same normalised weight, a weighted *arithmetic* mean.

#ifndef SHEXP_PROBE_BINDING
#define SHEXP_PROBE_BINDING 0
#endif
#ifndef SHEXP_CELL_BINDING
#define SHEXP_CELL_BINDING 1
#endif
#ifndef SHEXP_DFG_UNIT
#define SHEXP_DFG_UNIT 0
#endif
#ifndef SHEXP_MAX_BLEND
#define SHEXP_MAX_BLEND 16
#endif
// Hooks for cost counters (benchmarks/bench_shader.py, tests): called once per GGX BRDF evaluation and once per
// probe light drawn (a non-zero light row).  Empty by default.
#ifndef SHEXP_COUNT_BRDF
#define SHEXP_COUNT_BRDF()
#endif
#ifndef SHEXP_COUNT_LIGHT
#define SHEXP_COUNT_LIGHT()
#endif

layout(std430, binding = SHEXP_PROBE_BINDING) restrict readonly buffer ShexpProbeBuffer { uint shexp_words[]; };
layout(std430, binding = SHEXP_CELL_BINDING) restrict readonly buffer ShexpCellBuffer { int shexp_cells[]; };
layout(binding = SHEXP_DFG_UNIT) uniform sampler2D shexp_dfg;

const uint SHEXP_FLOAT32 = 1u;
const uint SHEXP_FLOAT16 = 2u;
const uint SHEXP_FLAG_ATTENUATION = 1u;  // header bytes 48-59: f32 c_p, c_q, c_t
const uint SHEXP_FLAG_TAIL = 2u;         // header bytes 60-63: u32 tail degree; records carry t
const uint SHEXP_FLAG_LIGHTS = 4u;       // header bytes 64-71: u32 lights per record, u32 their offset
const uint SHEXP_FLAG_ALPHA_TERMS = 8u;  // version 2, header bytes 72-83: P alpha orders 1, 2 (degree + 1), Q' degree
const uint SHEXP_FLAG_P_LOBE = 16u;      // version 2, header bytes 84-91: f16 kappa, e, beta, f of P's lobe
const uint SHEXP_FLAG_SHARED_LIGHTS = 32u;  // version 3, header bytes 96-103: u32 source table offset, source count
const uint SHEXP_NO_SOURCE = 0xffffffffu;
const float SHEXP_PI = 3.14159265358979;
const float SHEXP_SQRT2 = 1.4142135623730951;
const float SHEXP_Y00 = 0.28209479177387814;  // sqrt(1 / (4 pi))

// -- header (version 1: 64 bytes = words 0..15, 80 = words 0..19 in its light layout;
//    version 2: 96 bytes = words 0..23) -------------------------------------------
#ifdef SHEXP_SPECIALISED
// A specialised decoder (usd-shexp export writes one: the buffer's model as SHEXP_FIXED_* constants before
// this file) answers the header's questions with compile-time constants: no header word is read per value.
uint shexp_version() { return SHEXP_FIXED_VERSION; }
uint shexp_probe_count() { return shexp_words[3]; }
int shexp_p_degree() { return SHEXP_FIXED_LP; }
int shexp_q_degree() { return SHEXP_FIXED_LQ; }
uint shexp_scalar_type() { return SHEXP_FIXED_SCALAR; }
uint shexp_stride() { return SHEXP_FIXED_STRIDE; }
uint shexp_first_record() { return SHEXP_FIXED_FIRST; }
vec2 shexp_alpha_range() { return vec2(SHEXP_FIXED_ALPHA_MIN, SHEXP_FIXED_ALPHA_MAX); }
uint shexp_flags() { return SHEXP_FIXED_FLAGS; }
vec3 shexp_attenuation() { return vec3(SHEXP_FIXED_C_P, SHEXP_FIXED_C_Q, SHEXP_FIXED_C_T); }
int shexp_t_degree() { return SHEXP_FIXED_LT; }
uint shexp_light_count() { return SHEXP_FIXED_LIGHTS; }
uint shexp_light_offset() { return SHEXP_FIXED_LIGHT_OFFSET; }
int shexp_p_alpha_degree(int k) { return k == 1 ? SHEXP_FIXED_L1 : k == 2 ? SHEXP_FIXED_L2 : -1; }
int shexp_q_alpha_degree() { return SHEXP_FIXED_LQA; }
vec4 shexp_p_lobe() { return SHEXP_FIXED_LOBE; }
#else
uint shexp_version() { return shexp_words[2]; }
uint shexp_probe_count() { return shexp_words[3]; }
int shexp_p_degree() { return int(shexp_words[4]); }
int shexp_q_degree() { return int(shexp_words[5]); }
uint shexp_scalar_type() { return shexp_words[6]; }
uint shexp_stride() { return shexp_words[7]; }
uint shexp_first_record() { return shexp_words[8]; }
vec2 shexp_alpha_range() { return vec2(uintBitsToFloat(shexp_words[9]), uintBitsToFloat(shexp_words[10])); }
uint shexp_flags() { return shexp_words[11]; }

// (c_p, c_q, c_t); 0.5 each when the attenuation flag is clear.
vec3 shexp_attenuation() {
    if ((shexp_flags() & SHEXP_FLAG_ATTENUATION) == 0u) return vec3(0.5);
    return vec3(uintBitsToFloat(shexp_words[12]), uintBitsToFloat(shexp_words[13]), uintBitsToFloat(shexp_words[14]));
}

// Tail degree Lt, or -1 when the records carry no tail block.
int shexp_t_degree() {
    return (shexp_flags() & SHEXP_FLAG_TAIL) != 0u ? int(shexp_words[15]) : -1;
}

// Probe lights per record L (0 when the lights flag is clear).
uint shexp_light_count() {
    return (shexp_flags() & SHEXP_FLAG_LIGHTS) != 0u ? shexp_words[16] : 0u;
}

// Byte offset of the light block from a record's start (header word 17).
uint shexp_light_offset() { return shexp_words[17]; }

// Header word w of version 2's alpha-term degrees (bytes 72-83 = words 18..20); 0 without alpha terms.
uint shexp_alpha_word(uint w) {
    return shexp_version() >= 2u && (shexp_flags() & SHEXP_FLAG_ALPHA_TERMS) != 0u ? shexp_words[w] : 0u;
}

// Degree L_k of P's alpha term of order k (1 or 2), and L' of Q's; -1 when the records carry none.
int shexp_p_alpha_degree(int k) { return int(shexp_alpha_word(17u + uint(k))) - 1; }
int shexp_q_alpha_degree() { return shexp_alpha_word(20u) >= 1u ? int(shexp_alpha_word(20u)) : -1; }

// (kappa, e, beta, f) of P's lobe: P at d = normalize((1 - s) r + s n), s = kappa sqrt(alpha) (1 - n.v)^e,
// attenuated at alpha_p = alpha (1 - beta (1 - n.v)^f); (0, 1, 0, 1) when the flag is clear (d = r, alpha_p = alpha).
vec4 shexp_p_lobe() {
    if (shexp_version() < 2u || (shexp_flags() & SHEXP_FLAG_P_LOBE) == 0u) return vec4(0.0, 1.0, 0.0, 1.0);
    return vec4(unpackHalf2x16(shexp_words[21]), unpackHalf2x16(shexp_words[22]));
}
#endif  // SHEXP_SPECIALISED

// -- records ---------------------------------------------------------------------
// World position (stage units) in xyz, influence radius in w.
vec4 shexp_position_radius(uint record) {
    uint w = (shexp_first_record() + record * shexp_stride()) / 4u;
    return uintBitsToFloat(uvec4(shexp_words[w], shexp_words[w + 1u], shexp_words[w + 2u], shexp_words[w + 3u]));
}

// Scalar s of a record's coefficient block (which starts 16 bytes into the record).
float shexp_scalar(uint record, uint s) {
    uint w = (shexp_first_record() + record * shexp_stride() + 16u) / 4u;
    if (shexp_scalar_type() == SHEXP_FLOAT32) return uintBitsToFloat(shexp_words[w + s]);
    vec2 pair = unpackHalf2x16(shexp_words[w + s / 2u]);  // .x: the lower address
    return (s & 1u) == 0u ? pair.x : pair.y;
}

// RGB coefficient j of a record: P is j in [0, (Lp+1)^2), Q follows without
// its constant term, then the tail block, then the alpha terms (P order 1,
// P order 2, Q' without its constant term).
vec3 shexp_coefficient(uint record, uint j) {
    return vec3(shexp_scalar(record, 3u * j), shexp_scalar(record, 3u * j + 1u), shexp_scalar(record, 3u * j + 2u));
}

// Probe light j of a record at the header's light block offset: unit
// direction toward the light, RGB power (float32 always) and angular diameter
// in degrees (0: a point light).  Version 2, float32 records: 7 float32
// [d, angle, P]; float16 records: 4 float16 [d, angle], then 3 float32 [P]
// (5 words); version 1: 6 float32 [d, P], angle 0.  A padding row is all zero.
void shexp_light(uint record, uint j, out vec3 direction, out vec3 power, out float angle) {
    bool v1 = shexp_version() < 2u, halves = !v1 && shexp_scalar_type() == SHEXP_FLOAT16;
    uint w = (shexp_first_record() + record * shexp_stride() + shexp_light_offset()) / 4u + (v1 ? 6u : halves ? 5u : 7u) * j;
    if (halves) {
        vec2 xy = unpackHalf2x16(shexp_words[w]), za = unpackHalf2x16(shexp_words[w + 1u]);  // .x: the lower address
        direction = vec3(xy, za.x);
        angle = za.y;
        w += 2u;
    } else {
        direction = uintBitsToFloat(uvec3(shexp_words[w], shexp_words[w + 1u], shexp_words[w + 2u]));
        angle = v1 ? 0.0 : uintBitsToFloat(shexp_words[w + 3u]);
        w += v1 ? 3u : 4u;
    }
    power = uintBitsToFloat(uvec3(shexp_words[w], shexp_words[w + 1u], shexp_words[w + 2u]));
}

// -- shared lights (version 3) -------------------------------------------------------
// A record's light block holds L rows of 4 words [source index + 1 (0: padding), P_r, P_g, P_b] (float32 power),
// the sources ascending; the source table (header word 24: its byte offset) rows of 4 float32 [d, angle].
uint shexp_shared_source(uint record, uint j) {  // the source of row j, SHEXP_NO_SOURCE past the record's
    if (j >= shexp_light_count()) return SHEXP_NO_SOURCE;
    uint s = shexp_words[(shexp_first_record() + record * shexp_stride() + shexp_light_offset()) / 4u + 4u * j];
    return s == 0u ? SHEXP_NO_SOURCE : s - 1u;
}
vec3 shexp_shared_power(uint record, uint j) {
    uint w = (shexp_first_record() + record * shexp_stride() + shexp_light_offset()) / 4u + 4u * j + 1u;
    return uintBitsToFloat(uvec3(shexp_words[w], shexp_words[w + 1u], shexp_words[w + 2u]));
}
vec4 shexp_source(uint s) {  // unit direction toward the light, angular diameter (degrees)
    uint w = shexp_words[24] / 4u + 4u * s;
    return uintBitsToFloat(uvec4(shexp_words[w], shexp_words[w + 1u], shexp_words[w + 2u], shexp_words[w + 3u]));
}

// -- blends: up to SHEXP_MAX_BLEND (record, weight) pairs ---------------------------
struct ShexpBlend {
    uint record[SHEXP_MAX_BLEND];
    float weight[SHEXP_MAX_BLEND];
    int count;
};

ShexpBlend shexp_blend_empty() {
    ShexpBlend b;
    b.count = 0;
    for (int i = 0; i < SHEXP_MAX_BLEND; ++i) { b.record[i] = 0u; b.weight[i] = 0.0; }
    return b;
}

ShexpBlend shexp_blend_single(uint record) {
    ShexpBlend b = shexp_blend_empty();
    b.record[0] = record;
    b.weight[0] = 1.0;
    b.count = 1;
    return b;
}

// Add weight w to a record (merging with an entry already there).  When the
// blend is full the entry of least weight is replaced if w is larger.
void shexp_blend_add(inout ShexpBlend b, uint record, float w) {
    if (!(w > 0.0)) return;
    int least = 0;
    for (int i = 0; i < b.count; ++i) {
        if (b.record[i] == record) { b.weight[i] += w; return; }
        if (b.weight[i] < b.weight[least]) least = i;
    }
    if (b.count < SHEXP_MAX_BLEND) {
        b.record[b.count] = record;
        b.weight[b.count] = w;
        b.count += 1;
    } else if (w > b.weight[least]) {
        b.record[least] = record;
        b.weight[least] = w;
    }
}

float shexp_blend_total(ShexpBlend b) {
    float total = 0.0;
    for (int i = 0; i < b.count; ++i) total += b.weight[i];
    return total;
}

// Weighted sum of coefficient j over the blend (weights already normalised).
vec3 shexp_blend_coefficient(ShexpBlend b, uint j) {
    vec3 c = vec3(0.0);
    for (int i = 0; i < b.count; ++i) c += b.weight[i] * shexp_coefficient(b.record[i], j);
    return c;
}

// -- influence of authored probes --------------------------------------------------
// w = (1 - (d/R)^2)^2 inside the influence sphere of radius R, 0 outside:
// 1 at the probe, falling smoothly to 0 (with zero slope) at R.
float shexp_influence_weight(uint record, vec3 x) {
    vec4 pr = shexp_position_radius(record);
    vec3 d = x - pr.xyz;
    float t = max(1.0 - dot(d, d) / (pr.w * pr.w), 0.0);
    return t * t;
}

// -- probe volumes: a regular grid of records --------------------------------------
// origin: world position of cell (0,0,0); cell (i,j,k) sits at origin + (i,j,k) * spacing;
// its record is shexp_cells[cell_offset + (i * dims.y + j) * dims.z + k] (-1: no probe).
struct ShexpVolume {
    vec3 origin;
    vec3 spacing;
    ivec3 dims;
    int cell_offset;
};

int shexp_volume_cell(ShexpVolume vol, ivec3 c) {
    return shexp_cells[vol.cell_offset + (c.x * vol.dims.y + c.y) * vol.dims.z + c.z];
}

// Add the trilinear weights of the 8 grid probes around x, times scale.  x is
// clamped into the grid's box; corners without a probe (-1) are dropped and
// the remaining weights renormalised to sum to scale.  Returns false when no
// corner has a probe.
bool shexp_blend_add_volume(inout ShexpBlend b, ShexpVolume vol, vec3 x, float scale) {
    vec3 g = clamp((x - vol.origin) / vol.spacing, vec3(0.0), vec3(vol.dims - 1));
    ivec3 i0 = min(ivec3(floor(g)), max(vol.dims - 2, ivec3(0)));
    ivec3 i1 = min(i0 + 1, vol.dims - 1);
    vec3 f = g - vec3(i0);
    int rec[8];
    float wgt[8];
    float present = 0.0;
    for (int corner = 0; corner < 8; ++corner) {
        bvec3 hi = bvec3((corner & 4) != 0, (corner & 2) != 0, (corner & 1) != 0);
        ivec3 c = ivec3(hi.x ? i1.x : i0.x, hi.y ? i1.y : i0.y, hi.z ? i1.z : i0.z);
        vec3 t = mix(vec3(1.0) - f, f, vec3(hi));
        rec[corner] = shexp_volume_cell(vol, c);
        wgt[corner] = rec[corner] >= 0 ? t.x * t.y * t.z : 0.0;
        present += wgt[corner];
    }
    if (!(present > 0.0)) return false;
    for (int corner = 0; corner < 8; ++corner) {
        if (rec[corner] >= 0) shexp_blend_add(b, uint(rec[corner]), wgt[corner] * scale / present);
    }
    return true;
}

// The reference composition at a world point x: authored probes
// [authored_first, authored_first + authored_count) by influence weight, one
// volume (when use_volume) filling in with weight max(0, 1 - sum of the
// authored weights); where nothing has weight, the nearest authored probe.
ShexpBlend shexp_blend_at(vec3 x, uint authored_first, uint authored_count, ShexpVolume vol, bool use_volume) {
    ShexpBlend b = shexp_blend_empty();
    float local = 0.0;
    uint nearest = authored_first;
    float best = 3.4e38;
    for (uint k = authored_first; k < authored_first + authored_count; ++k) {
        float w = shexp_influence_weight(k, x);
        shexp_blend_add(b, k, w);
        local += w;
        vec3 d = x - shexp_position_radius(k).xyz;
        if (dot(d, d) < best) { best = dot(d, d); nearest = k; }
    }
    if (use_volume && local < 1.0) shexp_blend_add_volume(b, vol, x, 1.0 - local);
    if (b.count == 0 && authored_count > 0u) b = shexp_blend_single(nearest);
    return b;
}

// -- DFG table -----------------------------------------------------------------
// (A, B)(n.v, alpha), bilinear between the table's nodes exactly as usd-shexp's
// numpy code does (texelFetch, so no fixed-point filter weights).  With hardware
// filtering the same lookup is texture(shexp_dfg, (vec2(x, y) + 0.5) / N).
vec2 shexp_dfg_lookup(float n_dot_v, float alpha) {
    int size = textureSize(shexp_dfg, 0).x;
    float last = float(size - 1);
    float x = clamp(n_dot_v, 0.0, 1.0) * last;
    float y = sqrt(clamp(alpha, 0.0, 1.0)) * last;
    int x0 = min(int(floor(x)), size - 2);
    int y0 = min(int(floor(y)), size - 2);
    float fx = x - float(x0);
    float fy = y - float(y0);
    vec2 t00 = texelFetch(shexp_dfg, ivec2(x0, y0), 0).xy;
    vec2 t10 = texelFetch(shexp_dfg, ivec2(x0 + 1, y0), 0).xy;
    vec2 t01 = texelFetch(shexp_dfg, ivec2(x0, y0 + 1), 0).xy;
    vec2 t11 = texelFetch(shexp_dfg, ivec2(x0 + 1, y0 + 1), 0).xy;
    return mix(mix(t00, t10, fx), mix(t01, t11, fx), fy);
}

// -- reconstruction --------------------------------------------------------------
// sum over SH indices i in [first_index, (degree+1)^2) of
// exp(-l(l+1) c alpha) Y_i(d) C_{block + i - first_index}, C from the blend.
// Normalised recurrence (Ybar_l^m = K_l^m P_l^m, the sin^m theta factor taken
// by (x + i y)^m):
//   Ybar_0^0 = 1/sqrt(4 pi),  Ybar_m^m = sqrt((2m+1)/(2m)) Ybar_{m-1}^{m-1}
//   Ybar_l^m = a (z Ybar_{l-1}^m - b Ybar_{l-2}^m),
//   a = sqrt((4l^2-1)/(l^2-m^2)),  b = sqrt(((l-1)^2-m^2)/(4(l-1)^2-1))
//   Y_l^0 = Ybar_l^0,  Y_l^{+m} = sqrt2 Ybar_l^m Re (x+iy)^m,  Y_l^{-m} = sqrt2 Ybar_l^m Im (x+iy)^m
vec3 shexp_sh_sum(ShexpBlend b, uint block, int degree, int first_index, vec3 d, float alpha, float c) {
    vec3 acc = vec3(0.0);
    float cm = 1.0, sm = 0.0;  // Re and Im of (x + i y)^m
    float ymm = SHEXP_Y00;
    for (int m = 0; m <= degree; ++m) {
        if (m > 0) {
            float next = cm * d.x - sm * d.y;
            sm = cm * d.y + sm * d.x;
            cm = next;
            ymm *= sqrt(float(2 * m + 1) / float(2 * m));
        }
        float y_prev = 0.0, y_cur = ymm;
        for (int l = m; l <= degree; ++l) {
            if (l > m) {
                float a = sqrt(float(4 * l * l - 1) / float(l * l - m * m));
                float bb = sqrt(float((l - 1) * (l - 1) - m * m) / float(4 * (l - 1) * (l - 1) - 1));
                float y_next = a * (d.z * y_cur - bb * y_prev);
                y_prev = y_cur;
                y_cur = y_next;
            }
            float g = exp(-float(l * (l + 1)) * c * alpha);
            int centre = l * l + l;
            if (m == 0) {
                if (centre >= first_index) acc += g * y_cur * shexp_blend_coefficient(b, block + uint(centre - first_index));
            } else {
                vec3 cpos = shexp_blend_coefficient(b, block + uint(centre + m - first_index));
                vec3 cneg = shexp_blend_coefficient(b, block + uint(centre - m - first_index));
                acc += g * SHEXP_SQRT2 * y_cur * (cm * cpos + sm * cneg);
            }
        }
    }
    return acc;
}

// -- probe lights -----------------------------------------------------------------
// Add weight * power * x to e0 and weight * power * x (1 - l.h)^5 to e1, with
// x = D(n.h) V(n.v, max(n.l, nl_floor)) * cosine the GGX BRDF of a directional light from
// unit direction l, h = normalize(v + l), nv = clamp(n.v, 0, 1):
//   D = a2 / (pi t^2),  t = (n.h)^2 (a2 - 1) + 1,  a2 = alpha^2
//   V = 0.5 / (n.l sqrt(nv^2 (1 - a2) + a2) + nv sqrt((n.l)^2 (1 - a2) + a2))
// cosine < 0: the light's own max(n.l, 0) (a point light or a node: nothing below the horizon);
// else the given factor.
void shexp_brdf_add(vec3 l, vec3 power, float weight, vec3 n, vec3 v, float nv, float alpha, float cosine,
                    float nl_floor, inout vec3 e0, inout vec3 e1) {
    SHEXP_COUNT_BRDF();
    float nl = dot(n, l);
    if (cosine < 0.0) {
        if (!(nl > 0.0)) return;
        cosine = min(nl, 1.0);
    }
    nl = clamp(nl, nl_floor, 1.0);
    vec3 hv = v + l;
    vec3 h = hv / max(length(hv), 1e-30);
    float a2 = alpha * alpha;
    float nh = dot(n, h);
    float t = nh * nh * (a2 - 1.0) + 1.0;
    float d = a2 / (SHEXP_PI * t * t);
    float vis = 0.5 / (nl * sqrt(nv * nv * (1.0 - a2) + a2) + nv * sqrt(nl * nl * (1.0 - a2) + a2));
    float s = 1.0 - clamp(dot(l, h), 0.0, 1.0);  // = v.h for a unit l
    float s2 = s * s;
    vec3 x = (weight * d * vis * cosine) * power;
    e0 += x;
    e1 += x * (s2 * s2 * s);
}

// One directional light's GGX terms (a point light), times weight, added to e0 and e1.
void shexp_light_add(vec3 l, vec3 power, float weight, vec3 n, vec3 v, float nv, float alpha,
                     inout vec3 e0, inout vec3 e1) {
    shexp_brdf_add(l, power, weight, n, v, nv, alpha, -1.0, 0.0, e0, e1);
}

// integral of max(n.l, 0) over a disc of half-angle theta (sin^2 theta = s2) at n.d = ct (sr): the
// illuminance of a spherical cap; where it crosses the horizon Snyder's closed form, summed as
// s2 (ct acos y + z) + (atan z - z), z = u / x (probe_lights.clipped_cosine), so a narrow disc keeps its digits.
float shexp_clipped_cosine(float ct, float s2) {
    if (ct * ct > s2) return SHEXP_PI * s2 * max(ct, 0.0);
    float st = sqrt(max(1.0 - ct * ct, 0.0));
    float x = sqrt(max(1.0 / s2 - 1.0, 0.0));  // cot theta
    float y = clamp(-x * ct / max(st, 1e-30), -1.0, 1.0);
    float z = st * sqrt(1.0 - y * y) / max(x, 1e-30);
    float z2 = z * z;
    float atan_minus = z < 0.25 ? z * z2 * (-1.0 / 3.0 + z2 * (1.0 / 5.0 + z2 * (-1.0 / 7.0 + z2 / 9.0))) : atan(z) - z;
    float acos_y = 2.0 * atan(sqrt(max(1.0 - y, 0.0)), sqrt(1.0 + y));  // acos(y); Mesa's acos is coarser than its atan
    return max(s2 * (ct * acos_y + z) + atan_minus, 0.0);
}

// GGX D(n.h) and Schlick's (1 - l.h)^5 of a disc node l (unit), as in shexp_brdf_add; one GGX evaluation.
vec2 shexp_disc_node(vec3 l, vec3 n, vec3 v, float a2) {
    SHEXP_COUNT_BRDF();
    vec3 hv = v + l;
    vec3 h = hv / max(length(hv), 1e-30);
    float nh = dot(n, h);
    float t = nh * nh * (a2 - 1.0) + 1.0;
    float s = 1.0 - clamp(dot(l, h), 0.0, 1.0);
    float s2 = s * s;
    return vec2(1.0, s2 * s2 * s) * (a2 / (SHEXP_PI * t * t));
}

// Smith's V(n.v, n.l) of shexp_brdf_add at a given n.l.
float shexp_disc_vis(float nl, float nv, float a2) {
    return 0.5 / (nl * sqrt(nv * nv * (1.0 - a2) + a2) + nv * sqrt(nl * nl * (1.0 - a2) + a2));
}

// A disc light of angular diameter angle (degrees) about d: the two-node rule of
// usd_shexp/model/probe_lights.py; angle 0: the point light d (as stored).  Two GGX evaluations a disc:
//   t = normalize(n - (n.d) d)  (t1 below when tau = |n - (n.d) d| <= 1e-6),  b = d x t
//   t1 = normalize(cross(d, |d.x| < 0.9 ? +X : +Y))                                  (d normalised)
//   c = cos(angle / 2),  s^2 = (1 - c)(2 + c) / 3,  mu = sqrt(1 - s^2)
//   sigma = min(tau s^2 / (2 max(n.d, 0.05)), s),  l_c = normalize(mu d + sigma t)
//   l_+- = normalize(mu d + sigma t +- 0.91 s / sqrt(2) b),  nu_+- = clamp(n.l_c +- 0.8 tau s / sqrt(2), 1e-4, 1)
//   E0 += P / Omega I [sum_+- 1/2 D(l_+-)] [sum_+- 1/2 V(nu_+-)],  E1 the same with D (1 - l.h)^5,
//   Omega = 2 pi (1 - c),  I = shexp_clipped_cosine
// 1 - c = 2 sin^2(angle / 4), so a narrow disc keeps its width in float32.
void shexp_disc_light_add(vec3 d, vec3 power, float angle, float weight, vec3 n, vec3 v, float nv, float alpha,
                          inout vec3 e0, inout vec3 e1) {
    float len = length(d);
    if (!(len > 0.0)) return;  // a padding row (all zero)
    SHEXP_COUNT_LIGHT();
    d /= len;  // a float16 direction is unit only to about 5e-4
#if !defined(SHEXP_SPECIALISED) || SHEXP_FIXED_POINT_LIGHTS
    if (!(angle > 0.0)) { shexp_light_add(d, power, weight, n, v, nv, alpha, e0, e1); return; }
#endif
    float nd = dot(n, d);
    float half_sin = sin(radians(angle) * 0.25);
    float one_minus_c = 2.0 * half_sin * half_sin;
    float sin2 = one_minus_c * (2.0 - one_minus_c);  // sin^2(angle / 2)
    float cosine = shexp_clipped_cosine(nd, sin2) / (4.0 * SHEXP_PI * half_sin * half_sin);  // I / Omega
    if (!(cosine > 0.0)) return;  // below the horizon
    vec3 t = n - nd * d;
    float tl = length(t);
    t = tl > 1e-6 ? t / tl : normalize(cross(d, abs(d.x) < 0.9 ? vec3(1.0, 0.0, 0.0) : vec3(0.0, 1.0, 0.0)));
    vec3 b = cross(d, t);
    float s = sqrt(one_minus_c * (3.0 - one_minus_c) / 3.0);
    float mu = sqrt(max(1.0 - s * s, 0.0));
    float sigma = min(tl * (0.5 * s * s) / max(nd, 0.05), s);
    vec3 centre = mu * d + sigma * t, offset = (0.91 * s * 0.7071067811865476) * b;
    float a2 = alpha * alpha;
    vec2 df = shexp_disc_node(normalize(centre + offset), n, v, a2) + shexp_disc_node(normalize(centre - offset), n, v, a2);
    float nl = dot(n, centre) / length(centre), spread = 0.8 * tl * s * 0.7071067811865476;
    float vis = shexp_disc_vis(clamp(nl + spread, 1e-4, 1.0), nv, a2) + shexp_disc_vis(clamp(nl - spread, 1e-4, 1.0), nv, a2);
    vec2 x = (0.25 * weight * cosine * vis) * df;  // the two nodes' mean D (and D F) times their mean V
    e0 += x.x * power;
    e1 += x.y * power;
}

// Shared lights (version 3) of a blend: the records' ascending source lists merged, each source drawn once
// with power sum_i w_i P_i (the blend's weights: the per-probe linear light blend, per source), times scale.
// (The rows are read by word address: base[i] is record i's light block, words 4 j .. 4 j + 3 its row j.)
void shexp_shared_lights_add(ShexpBlend b, float scale, vec3 n, vec3 v, float nv, float alpha,
                             inout vec3 e0, inout vec3 e1) {
    uint base[SHEXP_MAX_BLEND], head[SHEXP_MAX_BLEND], end[SHEXP_MAX_BLEND];
    uint rows = shexp_light_count(), table = shexp_words[24] / 4u;
    for (int i = 0; i < b.count; ++i) {
        base[i] = (shexp_first_record() + b.record[i] * shexp_stride() + shexp_light_offset()) / 4u;
        end[i] = base[i] + 4u * rows;
        uint s = shexp_words[base[i]];
        head[i] = s == 0u ? SHEXP_NO_SOURCE : s - 1u;
    }
    for (uint guard = 0u; guard < uint(b.count) * rows; ++guard) {
        uint s = SHEXP_NO_SOURCE;
        for (int i = 0; i < b.count; ++i) s = min(s, head[i]);
        if (s == SHEXP_NO_SOURCE) break;
        vec3 power = vec3(0.0);
        for (int i = 0; i < b.count; ++i) {
            if (head[i] != s) continue;
            uint w = base[i];
            power += b.weight[i] * uintBitsToFloat(uvec3(shexp_words[w + 1u], shexp_words[w + 2u], shexp_words[w + 3u]));
            base[i] = w + 4u;
            uint next = base[i] < end[i] ? shexp_words[base[i]] : 0u;
            head[i] = next == 0u ? SHEXP_NO_SOURCE : next - 1u;
        }
        uint t = table + 4u * s;
        vec4 src = uintBitsToFloat(uvec4(shexp_words[t], shexp_words[t + 1u], shexp_words[t + 2u], shexp_words[t + 3u]));
        shexp_disc_light_add(src.xyz, power, src.w, scale, n, v, nv, alpha, e0, e1);
    }
}

// The shared lights (version 3) of one record, times weight.
void shexp_record_shared_lights_add(uint record, float weight, vec3 n, vec3 v, float nv, float alpha,
                                    inout vec3 e0, inout vec3 e1) {
    uint w = (shexp_first_record() + record * shexp_stride() + shexp_light_offset()) / 4u, table = shexp_words[24] / 4u;
    for (uint j = 0u; j < shexp_light_count(); ++j, w += 4u) {
        uint s = shexp_words[w];
        if (s == 0u) break;  // padding: the rows after it are zero too
        uint t = table + 4u * (s - 1u);
        vec4 src = uintBitsToFloat(uvec4(shexp_words[t], shexp_words[t + 1u], shexp_words[t + 2u], shexp_words[t + 3u]));
        vec3 power = uintBitsToFloat(uvec3(shexp_words[w + 1u], shexp_words[w + 2u], shexp_words[w + 3u]));
        shexp_disc_light_add(src.xyz, power, src.w, weight, n, v, nv, alpha, e0, e1);
    }
}

vec3 shexp_evaluate_blend(ShexpBlend b, vec3 n, vec3 v, float alpha, vec3 f0);
vec3 shexp_evaluate(uint record, vec3 n, vec3 v, float alpha, vec3 f0);

#ifndef SHEXP_SPECIALISED
// E for a blend of probes (weights need not sum to 1: they are normalised here).
// n, v: unit world-space normal and direction toward the viewer; alpha: GGX
// alpha (perceptual roughness squared), clamped into the header's fitted
// range; f0: Schlick reflectance at normal incidence.  Linear RGB radiance.
// SHE blends in log space (the blended coefficients, evaluated once); the
// probe lights blend linearly (each probe's lights with its weight).
vec3 shexp_evaluate_blend(ShexpBlend b, vec3 n, vec3 v, float alpha, vec3 f0) {
    float total = shexp_blend_total(b);
    if (!(total > 0.0)) return vec3(0.0);
    for (int i = 0; i < b.count; ++i) b.weight[i] /= total;
    vec2 range = shexp_alpha_range();
    alpha = clamp(alpha, range.x, range.y);
    float nv = clamp(dot(n, v), 0.0, 1.0);
    vec3 r = normalize(2.0 * nv * n - v);
    vec3 h = normalize(n + r);
    vec3 c = shexp_attenuation();
    vec4 lobe = shexp_p_lobe();
    float grazing = max(1.0 - nv, 1e-30);  // pow(0, y) is undefined in GLSL
    float s = lobe.x * sqrt(alpha) * pow(grazing, lobe.y);
    vec3 d = normalize((1.0 - s) * r + s * n);  // P's direction (r without a lobe)
    float alpha_p = alpha * (1.0 - lobe.z * pow(grazing, lobe.w));  // P's roughness
    int lp = shexp_p_degree(), lq = shexp_q_degree(), lt = shexp_t_degree();
    uint np = uint((lp + 1) * (lp + 1)), nq = uint((lq + 1) * (lq + 1) - 1);
    uint nt = lt >= 0 ? uint((lt + 1) * (lt + 1)) : 0u;
    vec3 log_pq = shexp_sh_sum(b, 0u, lp, 0, d, alpha_p, c.x) + shexp_sh_sum(b, np, lq, 1, h, alpha, c.y);
    // the alpha terms follow the tail: phi^k times P's low bands, phi times Q's
    float phi = (2.0 * alpha - range.x - range.y) / (range.y - range.x), phi_k = 1.0;
    uint block = np + nq + nt;
    for (int k = 1; k <= 2; ++k) {
        int lk = shexp_p_alpha_degree(k);
        if (lk < 0) break;
        phi_k *= phi;
        log_pq += phi_k * shexp_sh_sum(b, block, lk, 0, d, alpha_p, c.x);
        block += uint((lk + 1) * (lk + 1));
    }
    int lq_alpha = shexp_q_alpha_degree();
    if (lq_alpha >= 1) log_pq += phi * shexp_sh_sum(b, block, lq_alpha, 1, h, alpha, c.y);
    vec3 pq = exp(min(log_pq, vec3(80.0)));
    vec3 tail = lt >= 0 ? exp(min(shexp_sh_sum(b, np + nq, lt, 0, r, alpha, c.z), vec3(80.0))) : vec3(1.0);
    vec2 ab = shexp_dfg_lookup(nv, alpha);
    vec3 e0 = (ab.x + ab.y) * pq, e1 = ab.y * pq * tail;
    uint lights = (shexp_flags() & SHEXP_FLAG_SHARED_LIGHTS) != 0u ? 0u : shexp_light_count();
    if (lights == 0u && shexp_light_count() > 0u) shexp_shared_lights_add(b, 1.0, n, v, nv, alpha, e0, e1);
    for (int i = 0; i < b.count; ++i) {
        for (uint j = 0u; j < lights; ++j) {
            vec3 l, power;
            float angle;
            shexp_light(b.record[i], j, l, power, angle);
            if (!(dot(l, l) > 0.0)) break;  // padding: the rows after a zero row are zero too
            shexp_disc_light_add(l, power, angle, b.weight[i], n, v, nv, alpha, e0, e1);
        }
    }
    return f0 * e0 + (vec3(1.0) - f0) * e1;
}

// E for one probe record.
vec3 shexp_evaluate(uint record, vec3 n, vec3 v, float alpha, vec3 f0) {
    return shexp_evaluate_blend(shexp_blend_single(record), n, v, alpha, f0);
}
#endif  // SHEXP_SPECIALISED: the specialised decoder's shexp_evaluate_blend and shexp_evaluate follow
