"""``usd-shexp export``: a stage's baked probes as an engine bundle (docs/engine.md).

:func:`collect_probes` reads every probe of a composed stage with
:func:`usd_shexp.usd.probe_io.read_probe` and sorts them into records:

* *authored* probes (every ``ShExpLightProbeAPI`` prim that is not a grid
  probe of a volume) first, in traversal order, each with its influence
  radius (``shexp:influenceRadius`` when authored and > 0, else
  :mod:`usd_shexp.export.influence`; the schema's fallback 0 means "the
  renderer's choice");
* then, per ``ShExpProbeVolumeAPI`` prim in traversal order, its grid probes
  (the children the bake generated, named ``probe_<i>_<j>_<k>``) in cell
  order ``(i, j, k)``, x slowest.  The grid is recomputed from the volume as
  the bake placed it (:func:`usd_shexp.usd.probes.grid_points` over the
  world bounds); a grid probe must lie within the bake's relocation reach
  (``VOLUME_MAX_SHIFT`` of the smallest spacing) of its cell's point, and
  its record keeps its true position.  Their record radius is ``|spacing|``
  (the reach of trilinear blending).  Any other child of a volume is an
  authored probe.

:func:`export_stage` writes ``probes.shexp``, ``probes.json``, ``dfg.f32``,
``dfg.exr`` and ``shexp.glsl`` (the decoder of that buffer,
:func:`usd_shexp.export.shader_source.specialised_shader`) into a folder at once
(:func:`usd_shexp.export.staged_folder.staged_folder`).  Every input problem
is an :class:`ExportError` with a one-line message naming the stage and prim.
Each record carries its probe's disc lights as ``read_probe`` returns them
(``ShExpProbe.lights``, float32) and its alpha terms; the buffer holds as
many light rows per record as the probe with the most has
(:func:`usd_shexp.export.probe_buffer.light_rows`), and it is the version-1
layout when no probe has lights or alpha terms, version 2 otherwise.  With
``shared_lights`` (the default) and some probe lit it is version 3: the
stage's lights clustered into one table of sources
(:func:`usd_shexp.export.light_table.share_lights`), each record listing the
sources it sees with its power, so a blend draws each source once.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom

from usd_shexp.export.dfg_files import EXR_NAME, RAW_NAME, write_dfg
from usd_shexp.export.influence import AUTHORED, default_radii
from usd_shexp.export.light_table import share_lights
from usd_shexp.export.probe_buffer import (
    SCALAR_TYPES,
    layout_of,
    light_rows,
    pack_records,
    probe_coefficients,
)
from usd_shexp.export.shader_source import specialised_shader
from usd_shexp.export.staged_folder import staged_folder
from usd_shexp.export.volume_texture import volume_texels
from usd_shexp.usd.probe_io import INFLUENCE_RADIUS, VOLUME_SPACING, ProbeDataError, read_probe
from usd_shexp.usd.probes import (
    VOLUME_MAX_SHIFT,
    grid_counts,
    grid_points,
    probe_prims,
    volume_prims,
    world_bounds,
)
from usd_shexp.usd.stage_files import check_outputs
from usd_shexp.usd.stage_io import open_stage

BINARY_NAME, MANIFEST_NAME, SHADER_NAME = "probes.shexp", "probes.json", "shexp.glsl"
#: every file :func:`export_stage` writes into its folder
BUNDLE_FILES = (BINARY_NAME, MANIFEST_NAME, RAW_NAME, EXR_NAME, SHADER_NAME)
#: the bake's name of a volume's grid probe, ``probe_<i>_<j>_<k>`` (zero-padded indices)
_GRID_NAME = re.compile(r"probe_(\d+)_(\d+)_(\d+)")
#: the name of a volume texture (:func:`texture_name`)
_TEXTURE_NAME = re.compile(r"volume_\d+\.rgba(16|32)f")
#: how far (a fraction of the smallest spacing) the bake's placement may move a grid probe
_MAX_SHIFT = VOLUME_MAX_SHIFT


class ExportError(ValueError):
    """The stage cannot be exported; the message names the stage, prim and attribute."""


@dataclass
class Record:
    """One probe of the buffer: prim path, world position ``(3,)``, radius, probe."""

    path: str
    position: tuple[float, float, float]
    radius: float
    radius_source: str
    probe: object
    volume: str | None = None
    cell: tuple[int, int, int] | None = None


@dataclass
class Volume:
    """A probe volume's grid: cell (i,j,k) at ``origin + (i,j,k) * spacing``; ``cells``: record or -1."""

    path: str
    origin: tuple[float, float, float]
    spacing: tuple[float, float, float]
    dims: tuple[int, int, int]
    cells: list[int] = field(default_factory=list)


@dataclass
class ExportSummary:
    """What :func:`export_stage` wrote."""

    output: str
    files: list[str]
    probes: int
    authored: int
    volumes: list[dict]
    dtype: str
    record_stride: int
    binary_bytes: int
    lights_per_record: int = 0

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _stage_bounds(stage, time):
    purposes = [UsdGeom.Tokens.default_, UsdGeom.Tokens.render]
    box = UsdGeom.BBoxCache(time, purposes).ComputeWorldBound(stage.GetPseudoRoot()).ComputeAlignedRange()
    if box.IsEmpty():
        return None
    return np.array(box.GetMin(), dtype=np.float64), np.array(box.GetMax(), dtype=np.float64)


def _read_all(stage, where: str, time) -> list[tuple[Usd.Prim, object]]:
    prims = probe_prims(stage)
    if not prims:
        raise ExportError(f"{where}: no baked probes: no prim has ShExpLightProbeAPI applied")
    good, bad = [], []
    for prim in prims:
        try:
            good.append((prim, read_probe(prim, time)))
        except ProbeDataError as exc:
            bad.append(_one_line(exc))
    if not good:
        raise ExportError(f"{where}: no baked probes: none of the {len(prims)} probe prims has coefficients "
                          f"({bad[0]}); bake the stage first (usd-shexp bake)")
    if bad:
        raise ExportError(f"{where}: {len(bad)} of {len(prims)} probes are not baked or not readable, "
                          f"first {bad[0]}; re-bake the stage so every probe has coefficients")
    return good


def _check_consistent(where: str, probes: list[tuple[Usd.Prim, object]]) -> None:
    """One buffer holds probes of one model: degrees, alpha-term degrees, range, attenuation, P's lobe, colour space.

    The number of probe lights may differ (the buffer pads to the most).
    """
    first_prim, first = probes[0]

    def key(p):
        return (layout_of(p), p.color_space)

    for prim, probe in probes:
        try:
            layout_of(probe)
        except ValueError as exc:  # e.g. more alpha-term orders than the buffer holds
            raise ExportError(f"{where}: <{prim.GetPath()}>: {_one_line(exc)}") from None

    for prim, probe in probes[1:]:
        if key(probe) != key(first):
            a, b = key(first), key(probe)
            raise ExportError(
                f"{where}: <{prim.GetPath()}> has a different probe model than <{first_prim.GetPath()}> "
                f"({b[0]} {b[1]} vs {a[0]} {a[1]}); one export holds probes of one model: re-bake with one setting"
            )


def _volume_grid(prim, where: str, time) -> Volume:
    spacing = np.array(prim.GetAttribute(VOLUME_SPACING).Get(time) or (1, 1, 1), dtype=np.float64)
    bounds = world_bounds(prim, time)
    if bounds is None or spacing.shape != (3,) or np.any(~(spacing > 0)):
        raise ExportError(f"{where}: probe volume <{prim.GetPath()}> has invalid bounds or {VOLUME_SPACING}")
    counts = grid_counts(bounds[0], bounds[1], spacing)
    try:
        _, points = grid_points(bounds[0], bounds[1], spacing)
    except (ValueError, OverflowError) as exc:
        raise ExportError(f"{where}: probe volume <{prim.GetPath()}>: {exc}") from None
    origin = points[0] if len(points) else bounds[0]
    dims = tuple(int(c) for c in counts)
    return Volume(str(prim.GetPath()), tuple(map(float, origin)), tuple(map(float, spacing)), dims, [-1] * int(np.prod(dims)))


def _grid_cell(volume: Volume, name: str, position: np.ndarray) -> tuple[int, int, int] | None:
    """The cell of a grid probe named ``probe_<i>_<j>_<k>``; None for a name of another form.

    Raises :class:`ExportError` (message without the stage) when the cell is
    outside the grid or the probe is farther from its cell's point than the
    bake's placement may move it.
    """
    match = _GRID_NAME.fullmatch(name)
    if not match:
        return None
    cell = tuple(int(c) for c in match.groups())
    point = np.asarray(volume.origin) + np.asarray(cell) * np.asarray(volume.spacing)
    reach = _MAX_SHIFT * min(volume.spacing) * (1 + 1e-6) + 1e-9 * max(1.0, float(np.abs(point).max()))
    if any(c >= d for c, d in zip(cell, volume.dims)) or np.linalg.norm(position - point) > reach:
        raise ExportError(f"is a probe of volume <{volume.path}> but not at its grid cell {cell} "
                          "(was the volume moved or resized after the bake?); re-bake the stage")
    return cell


def collect_probes(stage: Usd.Stage, where: str = "", time=Usd.TimeCode.Default()) -> tuple[list[Record], list[Volume]]:
    """``(records, volumes)`` of every baked probe of ``stage`` (order: module docstring).

    ``where`` names the stage in messages.  Raises :class:`ExportError` when
    there are no baked probes, some probes are not baked, probes disagree on
    the model, a volume has no baked probe, or a volume's child is off its grid.
    """
    where = where or stage.GetRootLayer().identifier
    probes = _read_all(stage, where, time)
    _check_consistent(where, probes)
    xcache = UsdGeom.XformCache(time)
    volumes = {str(p.GetPath()): _volume_grid(p, where, time) for p in volume_prims(stage)}
    authored, by_volume = [], {path: [] for path in volumes}
    for prim, probe in probes:
        position = np.array(xcache.GetLocalToWorldTransform(prim).ExtractTranslation(), dtype=np.float64)
        parent = str(prim.GetParent().GetPath())
        record = Record(str(prim.GetPath()), tuple(map(float, position)), 0.0, AUTHORED, probe)
        try:
            cell = _grid_cell(volumes[parent], prim.GetName(), position) if parent in volumes else None
        except ExportError as exc:
            raise ExportError(f"{where}: <{record.path}> {exc}") from None
        if cell is not None:
            record.volume, record.cell = parent, cell
            record.radius, record.radius_source = float(np.linalg.norm(volumes[parent].spacing)), "volumeSpacing"
            by_volume[parent].append(record)
        else:
            authored.append(record)
    _assign_radii(stage, where, authored, time)
    records = list(authored)
    for path, volume in volumes.items():
        found = sorted(by_volume[path], key=lambda r: r.cell)
        if not found:
            raise ExportError(f"{where}: probe volume <{path}> has no baked probes; bake the stage first (usd-shexp bake)")
        for r in found:
            i, j, k = r.cell
            volume.cells[(i * volume.dims[1] + j) * volume.dims[2] + k] = len(records)
            records.append(r)
    return records, list(volumes.values())


def _assign_radii(stage, where: str, authored: list[Record], time) -> None:
    if not authored:
        return
    positions = np.array([r.position for r in authored])
    radii, sources = default_radii(positions, _stage_bounds(stage, time), UsdGeom.GetStageMetersPerUnit(stage))
    for r, radius, source in zip(authored, radii, sources):
        given = float(r.probe.extra.get("influence_radius", 0.0))  # the schema's 0: "renderer's choice"
        if not (np.isfinite(given) and given >= 0.0):
            raise ExportError(f"{where}: <{r.path}>.{INFLUENCE_RADIUS}: must be finite and >= 0, got {given}")
        r.radius, r.radius_source = (given, AUTHORED) if given > 0.0 else (float(radius), source)


def texture_name(k: int, dtype: str) -> str:
    """The file of volume ``k``'s texture: raw little-endian RGBA texels, float16 or float32."""
    return f"volume_{k}.rgba{16 if dtype == 'float16' else 32}f"


def volume_textures(volumes: list[Volume], coefficients: np.ndarray, lights, dtype: str) -> list:
    """Each volume's :class:`usd_shexp.export.volume_texture.VolumeTexels`, or None where the buffer has
    per-record light rows (version 2: a texture carries shared lights only) or the texture would be too deep
    (the buffer path still serves the volume)."""
    shared = hasattr(lights, "slots")  # a LightTable (version 3), else (K, L, 7) rows
    if not shared and np.asarray(lights).shape[1]:
        return [None] * len(volumes)
    out = []
    for v in volumes:
        try:
            out.append(volume_texels(v.dims, v.cells, coefficients, lights if shared else None))
        except ValueError:
            out.append(None)
    return out


def manifest(stage, stage_path: str, records: list[Record], volumes: list[Volume], layout, dfg: dict,
             sources: int = 0, textures: list | None = None) -> dict:
    """The ``probes.json`` content (docs/engine.md, "The manifest"); ``sources``: version 3's shared lights;
    ``textures``: :func:`volume_textures`."""
    first = records[0].probe
    offset, vols = 0, []
    for k, (v, tex) in enumerate(zip(volumes, textures or [None] * len(volumes))):
        vols.append({"prim": v.path, "origin": list(v.origin), "spacing": list(v.spacing), "dims": list(v.dims),
                     "cellOffset": offset, "cells": v.cells, "texture": None if tex is None else {
                         "file": texture_name(k, layout.dtype), "format": "RGBA16F" if layout.dtype == "float16"
                         else "RGBA32F", "size": list(tex.size), "coefficientSlices": tex.slices,
                         "lightSlots": tex.slots, "lightSources": list(tex.sources)}})
        offset += len(v.cells)
    authored = sum(1 for r in records if r.volume is None)
    return {
        "format": "usd-shexp probe buffer",
        "layoutVersion": layout.version,
        "binary": BINARY_NAME,
        "shader": SHADER_NAME,
        "stage": os.path.abspath(stage_path),
        "scalarType": layout.dtype,
        "scalarTypeCode": SCALAR_TYPES[layout.dtype],
        "headerBytes": layout.header_bytes,
        "recordStride": layout.stride,
        "lightsPerRecord": layout.lights,
        "lightOffset": layout.light_offset if layout.lights else None,
        "lightSources": sources if layout.version == 3 else None,
        "lightTableOffset": layout.header_bytes + len(records) * layout.stride if layout.version == 3 else None,
        "probeCount": len(records),
        "pDegree": layout.p_degree,
        "qDegree": layout.q_degree,
        "tailDegree": layout.t_degree,
        "pAlphaDegrees": list(layout.p_alpha_degrees),
        "qAlphaDegree": layout.q_alpha_degree,
        "attenuation": list(layout.attenuation),
        "pLobe": list(layout.p_lobe),
        "alphaRange": list(layout.alpha_range),
        "colorSpace": first.color_space,
        "units": "stage units (positions, radii, grid origin and spacing)",
        "metersPerUnit": UsdGeom.GetStageMetersPerUnit(stage),
        "upAxis": str(UsdGeom.GetStageUpAxis(stage)),
        "authored": {"first": 0, "count": authored},
        "records": [
            {"prim": r.path, "position": list(r.position), "influenceRadius": r.radius,
             "influenceSource": r.radius_source, "volume": r.volume, "cell": list(r.cell) if r.cell else None,
             "lights": len(r.probe.lights)}
            for r in records
        ],
        "volumes": vols,
        "dfg": dfg,
    }


def export_stage(stage_path: str, output: str, dtype: str = "float16", time=Usd.TimeCode.Default(),
                 overwrite_stage_files: bool = False, shared_lights: bool = True) -> ExportSummary:
    """Export the baked probes of the stage at ``stage_path`` into the folder ``output``.

    ``dtype``: ``float16`` or ``float32`` coefficients; ``shared_lights``: layout version 3 when some probe
    has lights (one light table for the stage), else each record its own rows (version 2).  Raises
    :class:`ExportError` for bad input (nothing is written then), for an
    output folder that cannot be written, and for a bundle file that would
    replace a file the stage uses (unless ``overwrite_stage_files``:
    :mod:`usd_shexp.usd.stage_files`).
    """
    if dtype not in SCALAR_TYPES:
        raise ExportError(f"--dtype must be one of {sorted(SCALAR_TYPES)}, got {dtype!r}")
    stage = open_stage(stage_path, ExportError)
    records, volumes = collect_probes(stage, stage_path, time)
    names = list(BUNDLE_FILES) + [texture_name(k, dtype) for k in range(len(volumes))]
    check_outputs(stage, [os.path.join(output, n) for n in names], overwrite=overwrite_stage_files, error=ExportError)
    lights = light_rows([r.probe for r in records])  # (K, L, 7) float32, L = the most any probe has
    if shared_lights and lights.shape[1]:
        lights = share_lights(lights)  # one table of sources for the stage, each record its list of them
    rows = lights.slots if hasattr(lights, "slots") else lights.shape[1]
    layout = layout_of(records[0].probe, dtype, lights=rows, shared=hasattr(lights, "slots"))
    coefficients = np.stack([probe_coefficients(r.probe) for r in records])
    if dtype == "float16":
        over = np.flatnonzero(np.abs(coefficients).reshape(len(records), -1).max(axis=1) > np.finfo(np.float16).max)
        if over.size:
            raise ExportError(f"{stage_path}: <{records[int(over[0])].path}>: a coefficient exceeds float16's "
                              "range (65504); export with --dtype float32")
    data = pack_records(layout, [r.position for r in records], [r.radius for r in records], coefficients, lights)
    textures = volume_textures(volumes, coefficients, lights, dtype)
    try:
        with staged_folder(output, order=(BINARY_NAME, MANIFEST_NAME)) as tmp:
            with open(os.path.join(tmp, BINARY_NAME), "wb") as fh:
                fh.write(data)
            dfg = write_dfg(tmp)
            for k, tex in enumerate(textures):
                if tex is not None:
                    with open(os.path.join(tmp, texture_name(k, dtype)), "wb") as fh:
                        fh.write(np.ascontiguousarray(tex.texels, "<f2" if dtype == "float16" else "<f4").tobytes())
            with open(os.path.join(tmp, SHADER_NAME), "w", encoding="utf-8") as fh:
                rows = lights.rows() if layout.version == 3 else lights
                point = bool(np.any((rows[..., 6] == 0) & np.any(rows[..., :3] != 0, axis=-1)))
                fh.write(specialised_shader(layout, point))  # the decoder of this buffer (its model as constants)
            with open(os.path.join(tmp, MANIFEST_NAME), "w", encoding="utf-8") as fh:
                sources = len(lights.sources) if layout.version == 3 else 0
                json.dump(manifest(stage, stage_path, records, volumes, layout, dfg, sources, textures), fh, indent=1)
                fh.write("\n")
            files = sorted(os.listdir(tmp))
        for stale in set(os.listdir(output)) - set(files):  # an earlier export's textures of other volumes or dtype
            if _TEXTURE_NAME.fullmatch(stale):
                os.remove(os.path.join(output, stale))
    except OSError as exc:
        raise ExportError(_one_line(exc)) from None
    return ExportSummary(
        output=os.path.abspath(output),
        files=files,
        probes=len(records),
        authored=sum(1 for r in records if r.volume is None),
        volumes=[{"prim": v.path, "dims": list(v.dims), "probes": sum(c >= 0 for c in v.cells),
                  "texture": None if t is None else texture_name(k, dtype)}
                 for k, (v, t) in enumerate(zip(volumes, textures))],
        dtype=dtype,
        record_stride=layout.stride,
        binary_bytes=len(data),
        lights_per_record=layout.lights,
    )


__all__ = ["ExportError", "Record", "Volume", "ExportSummary", "collect_probes", "manifest", "texture_name",
           "volume_textures", "export_stage"]
