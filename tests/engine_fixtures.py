"""Test-side helpers of the export and shader tests: small probe stages and a buffer reader.

:func:`probe_stage` writes, with usd-core, a Y-up stage holding two authored
probes and a 3 x 2 x 2 probe volume whose grid probes are children named as
the bake names them, one grid cell left empty; every probe carries random
coefficients (:func:`random_probe`).  :func:`read_buffer` reads
``probes.shexp`` back with the struct module, from the layout table of
docs/engine.md alone (not with the writer's code).
"""

from __future__ import annotations


import numpy as np
from pxr import Gf, Usd, UsdGeom

from usd_shexp.model.probe import ShExpProbe
from usd_shexp.usd.probe_io import write_probe

#: The volume of :func:`probe_stage`: centre, size, spacing -> a 3 x 2 x 2 grid.
VOLUME = dict(centre=(1.0, 1.0, 0.0), size=(4.0, 2.0, 2.0), spacing=(2.0, 2.0, 2.0))
EMPTY_CELL = (1, 0, 1)
AUTHORED = {"/World/ProbeA": ((0.0, 3.0, 0.5), 2.5), "/World/ProbeB": ((3.5, 0.5, -1.0), None)}


def random_lights(rng, count: int, power=(5.0, 60.0), angle=(0.0, 0.0)) -> np.ndarray:
    """``(count, 7)`` probe lights: uniform unit directions, RGB power log-uniform in ``power``, angular
    diameter (degrees) uniform in ``angle`` (the default: point lights)."""
    d = rng.standard_normal((count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.c_[d, np.exp(rng.uniform(*np.log(power), (count, 3))), rng.uniform(*angle, count)]


def random_probe(rng, p_degree=4, q_degree=2, t_degree=-1, attenuation=None, scale=0.3, lights=0, angle=(0.0, 0.0),
                 p_alpha_degrees=(), q_alpha_degree=-1, p_lobe=None) -> ShExpProbe:
    """A probe with random coefficients: p_0 about 1.5 (log radiance), the rest N(0, scale).

    ``lights``: that many random probe lights (:func:`random_lights`, angular
    diameters in ``angle``); ``p_alpha_degrees``, ``q_alpha_degree``: alpha
    terms of those degrees, N(0, scale / 3) each; ``p_lobe``: P's lobe (None: none).
    """
    p = rng.normal(0.0, scale, ((p_degree + 1) ** 2, 3))
    p[0] += 1.5 + rng.uniform(-0.5, 0.5, 3)
    q = rng.normal(0.0, scale, ((q_degree + 1) ** 2 - 1, 3))
    kwargs = {}
    if t_degree >= 0 or attenuation is not None:
        kwargs = dict(attenuation=attenuation or (0.5, 0.5, 0.5), t_degree=t_degree,
                      t=rng.normal(0.0, scale, ((t_degree + 1) ** 2, 3)) if t_degree >= 0 else None)
    if lights:
        kwargs["lights"] = random_lights(rng, lights, angle=angle)
    if p_alpha_degrees or q_alpha_degree >= 1:
        kwargs.update(p_alpha_degrees=p_alpha_degrees, q_alpha_degree=q_alpha_degree,
                      p_alpha=rng.normal(0.0, scale / 3, (sum((d + 1) ** 2 for d in p_alpha_degrees), 3)),
                      q_alpha=rng.normal(0.0, scale / 3, (max((q_alpha_degree + 1) ** 2 - 1, 0), 3)))
    if p_lobe is not None:
        kwargs["p_lobe"] = p_lobe
    return ShExpProbe(p=p, q=q, p_degree=p_degree, q_degree=q_degree, **kwargs)


def volume_grid() -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """``(origin, spacing, dims)`` of the volume, computed from its box as the bake does."""
    centre, size, spacing = (np.asarray(VOLUME[k], dtype=np.float64) for k in ("centre", "size", "spacing"))
    lo, hi = centre - size / 2, centre + size / 2
    dims = (np.floor((hi - lo) / spacing + 1e-9) + 1).astype(int)
    origin = lo + 0.5 * ((hi - lo) - (dims - 1) * spacing)
    return origin, spacing, tuple(int(d) for d in dims)


def probe_stage(path: str, seed: int = 0, **probe_kwargs) -> dict[str, ShExpProbe]:
    """Write the stage at ``path``; returns the probe authored on each prim path."""
    rng = np.random.default_rng(seed)
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    probes = {}
    for prim_path, (pos, radius) in AUTHORED.items():
        xf = UsdGeom.Xform.Define(stage, prim_path)
        xf.AddTranslateOp().Set(Gf.Vec3d(*pos))
        probe = random_probe(rng, **probe_kwargs)
        if radius is not None:
            probe.extra["influence_radius"] = radius
        write_probe(probe, xf.GetPrim())
        probes[prim_path] = probe
    cube = UsdGeom.Cube.Define(stage, "/World/Volume")
    cube.CreateSizeAttr(1.0)
    cube.CreatePurposeAttr(UsdGeom.Tokens.guide)
    cube.AddTranslateOp().Set(Gf.Vec3d(*VOLUME["centre"]))
    cube.AddScaleOp().Set(Gf.Vec3f(*VOLUME["size"]))
    cube.GetPrim().ApplyAPI("ShExpProbeVolumeAPI")
    cube.GetPrim().GetAttribute("shexp:volume:spacing").Set(Gf.Vec3f(*VOLUME["spacing"]))
    origin, spacing, dims = volume_grid()
    centre, size = np.asarray(VOLUME["centre"]), np.asarray(VOLUME["size"])
    for cell in np.ndindex(*dims):
        if cell == EMPTY_CELL:
            continue
        world = origin + np.asarray(cell) * spacing
        xf = UsdGeom.Xform.Define(stage, f"/World/Volume/probe_{'_'.join(f'{c:02d}' for c in cell)}")
        xf.AddTranslateOp().Set(Gf.Vec3d(*((world - centre) / size)))  # local: under the volume's scale
        probe = random_probe(rng, **probe_kwargs)
        write_probe(probe, xf.GetPrim())
        probes[str(xf.GetPath())] = probe
    stage.GetRootLayer().Save()
    return probes


# -- an independent reader of probes.shexp, written from the layout table of docs/engine.md --
def read_buffer(data: bytes) -> dict:
    """Header fields and per-record ``position (K, 3)``, ``radius (K,)``, ``coefficients (K, T, 3)``
    (P, Q, t, the alpha terms), ``lights (K, L, 7)`` in probe order ``[d, P, angle]`` (L = 0 without the
    lights flag; angle 0 in version 1)."""
    import struct

    assert data[0:8] == b"SHEXPRB\x00", data[0:8]
    version, count, p_degree, q_degree, scalar, stride, offset = struct.unpack_from("<7I", data, 8)
    assert version in (1, 2), version
    alpha_lo, alpha_hi = struct.unpack_from("<2f", data, 36)
    (flags,) = struct.unpack_from("<I", data, 44)
    attenuation = struct.unpack_from("<3f", data, 48) if flags & 1 else (0.5, 0.5, 0.5)
    t_degree = struct.unpack_from("<I", data, 60)[0] if flags & 2 else -1
    lights, light_offset = struct.unpack_from("<2I", data, 64) if flags & 4 or version == 2 else (0, 0)
    order1, order2, q_alpha = struct.unpack_from("<3I", data, 72) if version == 2 else (0, 0, 0)
    p_alpha_degrees = tuple(d - 1 for d in (order1, order2) if d)
    triplets = (p_degree + 1) ** 2 + (q_degree + 1) ** 2 - 1 + ((t_degree + 1) ** 2 if t_degree >= 0 else 0)
    triplets += sum((d + 1) ** 2 for d in p_alpha_degrees) + ((q_alpha + 1) ** 2 - 1 if q_alpha else 0)
    size = {1: 4, 2: 2}[scalar]
    fmt = {1: "<f", 2: "<e"}[scalar]
    row = 24 if version == 1 else {1: 28, 2: 20}[scalar]
    positions, radii, coefficients, padding, light_rows = [], [], [], [], []
    for k in range(count):
        base = offset + k * stride
        x, y, z, r = struct.unpack_from("<4f", data, base)
        positions.append((x, y, z))
        radii.append(r)
        values = [struct.unpack_from(fmt, data, base + 16 + size * s)[0] for s in range(3 * triplets)]
        coefficients.append(np.array(values, dtype=np.float64).reshape(triplets, 3))
        end = base + 16 + size * 3 * triplets
        if lights:
            assert light_offset == -(-(16 + size * 3 * triplets) // 4) * 4, light_offset
            rows = []
            for j in range(lights):
                at = base + light_offset + row * j
                if version == 1:  # [d, P]: a point light
                    rows.append(struct.unpack_from("<6f", data, at) + (0.0,))
                else:  # [d, angle] in the scalar type, then [P] float32
                    d_angle = struct.unpack_from(fmt[0] + 4 * fmt[1], data, at)
                    rows.append(d_angle[:3] + struct.unpack_from("<3f", data, at + 4 * size) + d_angle[3:])
            light_rows.append(np.array(rows, dtype=np.float32).reshape(lights, 7))
            padding.append(data[end:base + light_offset] + data[base + light_offset + row * lights:base + stride])
        else:
            light_rows.append(np.zeros((0, 7), dtype=np.float32))
            padding.append(data[end:base + stride])
    return dict(
        version=version, count=count, p_degree=p_degree, q_degree=q_degree, scalar=scalar, stride=stride,
        offset=offset, alpha_range=(alpha_lo, alpha_hi), flags=flags, attenuation=attenuation, t_degree=t_degree,
        reserved=data[48:64] if not flags else b"", lights_per_record=lights, light_offset=light_offset,
        p_alpha_degrees=p_alpha_degrees, q_alpha_degree=q_alpha if q_alpha else -1,
        header_pad=data[84:96] if version == 2 else data[72:80] if flags & 4 else b"", lights=np.stack(light_rows), position=np.array(positions), radius=np.array(radii),
        coefficients=np.stack(coefficients), padding=padding, size=len(data),
    )
