"""Planning a bake: which probes are captured how, where their captures go, and the chunks.

The plan's records travel from here through the executors to the workers,
the journal and the layer (picklable: spawned pools and Dask send them):

* :class:`ProbeTask`: one probe to capture and fit;
* :class:`Chunk`: consecutive tasks captured and fitted together.

* :func:`plan` decides each probe's capture mode (``--capture``; ``auto``:
  the authored capture, else a ray-cast render when the stage has geometry,
  else the dome) and, for ray-cast probes, places them
  (:meth:`usd_shexp.capture.placement.Placement.relocate`): an authored probe inside
  geometry or on a surface is moved up to ``AUTHORED_MAX_SHIFT`` of the
  scene's size to the nearest free position, else it fails naming the
  reason; the authored position is kept (``moved_from``) for the report and
  the layer's record.
* :func:`capture_file`: one EXR per prim path, the path's names as folders;
  a name too long for a file system (over :data:`MAX_NAME_BYTES` bytes) is
  shortened to its first 64 characters, ``-`` and 16 hex digits of its
  sha256 (``-`` never occurs in a prim name, so no authored name collides).
* Fingerprints and chunks (:mod:`usd_shexp.usd.bake.journal`): a probe's
  input fingerprint, consecutive chunks in prim-path order, and what an
  earlier bake of the output still holds (:func:`reuse`).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, replace

import numpy as np

from usd_shexp import __version__
from usd_shexp.capture.placement import TOO_CLOSE
from usd_shexp.usd.bake.journal import chunk_fingerprint, file_digest, fingerprint, intact_capture
from usd_shexp.usd.bake.report import ProbeResult
from usd_shexp.usd.sublayer import relative

#: an authored probe may be moved this fraction of the scene's size (bounding-box diagonal) off geometry
AUTHORED_MAX_SHIFT = 0.02
#: ... to at least this fraction of the scene's size from every surface
AUTHORED_CLEARANCE = 0.001
#: longest file name (bytes) a capture gets before it is shortened; leaves room for temporary suffixes
MAX_NAME_BYTES = 200


@dataclass(frozen=True)
class ProbeTask:
    """One probe to capture and fit.

    ``mode``: how the worker gets its capture: ``raycast`` (render at
    ``position`` with ``seed``), ``file`` (resample ``source`` in
    ``color_space``) or ``written`` (the file at ``capture_out`` as it is: a
    re-used or already converted capture, or the dome's); ``planned_mode``:
    the mode planning chose (``raycast``, ``file`` or ``dome``: what the report
    says).  ``position``: world position of the capture (stage units);
    ``moved_from``: the authored position when placement moved a ray-cast
    probe.  ``capture_out``: the capture file (absolute); ``capture_rel``: the
    same, relative to the output layer (what the layer authors).
    ``fingerprint``: the probe's input fingerprint, ``chunk``: its chunk's
    (:mod:`usd_shexp.usd.bake.journal`).  ``reused``: ``"capture"`` when an
    earlier bake's capture is refitted.  ``capture_data``: the capture's bytes,
    for a farm worker that cannot read ``capture_out``.
    """

    path: str
    mode: str
    planned_mode: str
    position: tuple | None
    capture_out: str
    capture_rel: str
    seed: int = 0
    generated: bool = False
    moved_from: tuple | None = None
    source: str | None = None
    color_space: str | None = None
    fingerprint: str = ""
    chunk: str = ""
    reused: str | None = None
    capture_data: bytes | None = None


@dataclass(frozen=True)
class Chunk:
    """Tasks captured and fitted in one batch (the batch fixes the fit's bits).

    ``index``: the chunk's number (chunks are consecutive in prim-path order;
    the dome's, when there is one, comes last); ``fingerprint``: of its
    members' fingerprints, in order; ``dome``: the one shared dome capture,
    whose fit goes to every dome probe; ``remote``: sent to a farm worker
    (re-used captures travel as ``capture_data``).
    """

    index: int
    tasks: tuple[ProbeTask, ...]
    fingerprint: str
    dome: bool = False
    remote: bool = False


def probe_seed(seed: int, path: str) -> int:
    """Deterministic 63-bit seed of one probe: sha256 of ``"<seed>:<prim path>"``."""
    digest = hashlib.sha256(f"{int(seed)}:{path}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def file_name(name: str) -> str:
    """``name`` as a file-name component: itself, or shortened with a hash when over :data:`MAX_NAME_BYTES`."""
    if len(name.encode()) <= MAX_NAME_BYTES:
        return name
    return f"{name[:64]}-{hashlib.sha256(name.encode()).hexdigest()[:16]}"


def capture_file(captures_dir: str, path: str) -> str:
    """Capture file of prim ``path``: ``captures_dir/<path's names as folders>.exr`` (module doc)."""
    return os.path.join(captures_dir, *(file_name(n) for n in path.strip("/").split("/"))) + ".exr"


def plan(sites, mode, scene, dome_env, renderer, captures_dir, seed):
    """Capture mode and placement per site -> ``(tasks, dome_sites, failures)`` (module doc).

    ``tasks``: :class:`ProbeTask` s without fingerprints (:func:`fingerprinted`);
    ``captures_dir``: ``<output stem>_captures``, beside the output layer.
    """
    has_geometry = scene is not None and scene.triangle_count > 0
    tasks, dome_sites, failed = [], [], []
    placed = {}
    authored = [s for s in sites if not s.generated]
    if renderer is not None and authored:
        scale = renderer.scale
        moved = renderer.placement.relocate(np.array([s.position for s in authored]), AUTHORED_CLEARANCE * scale,
                                            AUTHORED_MAX_SHIFT * scale)
        placed = {s.path: (tuple(map(float, moved.points[i])), bool(moved.moved[i]), moved.reason[i])
                  for i, s in enumerate(authored)}
    for site in sites:
        m = mode
        if m == "auto":
            m = "file" if site.capture_asset else ("raycast" if has_geometry else "dome")
        result = ProbeResult(site.path, m, site.generated)
        position, moved_from = site.position, site.moved_from
        if m == "file" and not site.capture_asset:
            result.reason = "no shexp:capture is authored (--capture file)"
        elif m == "file" and not site.capture:
            result.reason = f"capture unreadable: @{site.capture_asset}@ does not resolve to a file"
        elif m == "dome" and dome_env is None:
            result.reason = "the stage has no DomeLight with an environment (--capture dome)"
        elif m == "raycast" and site.path in placed:
            new, was_moved, why = placed[site.path]
            if why is not None:
                what = "on a surface" if why == TOO_CLOSE else "inside geometry"
                result.reason = (f"probe is {what} (no free position within "
                                 f"{AUTHORED_MAX_SHIFT * renderer.scale:.4g} stage units)")
            elif was_moved:
                position, moved_from = new, site.position
        if result.reason:
            failed.append(result)
        elif m == "dome":
            dome_sites.append(site)
        else:
            out = capture_file(captures_dir, site.path)
            tasks.append(ProbeTask(
                path=site.path,
                mode=m,
                planned_mode=m,
                position=position,
                capture_out=out,
                capture_rel=relative(out, os.path.dirname(captures_dir)),
                seed=probe_seed(seed, site.path),
                generated=site.generated,
                moved_from=moved_from if m == "raycast" else None,
                source=site.capture,
                color_space=site.capture_color_space,
            ))
    return tasks, dome_sites, failed


# -- fingerprints and chunks -----------------------------------------------------------
def fingerprint_base(options) -> dict:
    capture = {"size": options.capture_size, "bounces": options.bounces, "supersample": options.supersample,
               "seed": options.seed}
    base = {"version": __version__, "capture": capture, "fit": asdict(options.fit_settings())}
    if getattr(options, "separate_lights", "none") != "none":  # (fingerprints of unseparated bakes unchanged)
        base["separate"] = options.separate_lights
    return base


def task_fingerprint(task: ProbeTask, base: dict, scene_hash: str | None) -> str:
    """The probe's input fingerprint (see :mod:`usd_shexp.usd.bake.journal`)."""
    record = {**base, "path": task.path, "mode": task.mode, "position": list(task.position)}
    if task.mode == "raycast":
        record["scene"] = scene_hash
    elif task.mode == "file":
        try:
            record["source"] = file_digest(task.source)
        except OSError:
            return ""  # never matches: the capture fails and is reported
        record["color_space"] = task.color_space
    return fingerprint(record)


def fingerprinted(tasks: list[ProbeTask], base: dict, scene_hash: str | None) -> list[ProbeTask]:
    """``tasks`` with their input fingerprints (``base``: :func:`fingerprint_base`)."""
    return [replace(t, fingerprint=task_fingerprint(t, base, scene_hash)) for t in tasks]


def make_chunks(tasks: list[ProbeTask], size: int) -> list[Chunk]:
    """Tasks sorted by prim path, cut into consecutive chunks of ``size`` (the last may be shorter)."""
    ordered = sorted(tasks, key=lambda t: t.path)
    chunks = []
    for index, start in enumerate(range(0, len(ordered), size)):
        members = ordered[start : start + size]
        fp = chunk_fingerprint([t.fingerprint for t in members])
        chunks.append(Chunk(index, tuple(replace(t, chunk=fp) for t in members), fp))
    return chunks


def reuse(chunk: Chunk, previous: dict, folder: str) -> Chunk | None:
    """What of ``chunk`` an earlier bake still holds: None when the whole chunk is re-usable, else the chunk to run.

    A probe holds when its fingerprint matches and its capture file is
    intact (:func:`usd_shexp.usd.bake.journal.intact_capture`: the digest the
    earlier bake recorded, or a whole read where it recorded none; the
    record's ``capture_digest`` is then set); such probes become ``written``
    (refit from the capture) unless every member holds with the same chunk
    fingerprint: then the coefficients themselves are re-used (None).  A
    missing or damaged capture is captured again.  ``previous``:
    :class:`usd_shexp.usd.bake.journal.Baked` by prim path; ``folder``: the output layer's.
    """
    holds = []
    for t in chunk.tasks:
        b = previous.get(t.path)
        ok = b is not None and b.fingerprint == t.fingerprint and b.capture == t.capture_rel
        if ok:
            b.capture_digest = intact_capture(os.path.join(folder, b.capture), b.capture_digest)
            ok = b.capture_digest is not None
        holds.append(ok)
    if all(holds) and all(previous[t.path].chunk == chunk.fingerprint for t in chunk.tasks):
        return None
    tasks = tuple(replace(t, reused="capture", mode="written") if ok else t for t, ok in zip(chunk.tasks, holds))
    return replace(chunk, tasks=tasks)


def remote_chunk(chunk: Chunk) -> Chunk:
    """The chunk as a farm worker needs it: re-used captures travel as bytes."""
    tasks = []
    for t in chunk.tasks:
        if t.mode == "written":
            with open(t.capture_out, "rb") as fh:
                t = replace(t, capture_data=fh.read())
        tasks.append(t)
    return replace(chunk, tasks=tuple(tasks), remote=True)


__all__ = ["ProbeTask", "Chunk", "plan", "probe_seed", "capture_file", "file_name", "fingerprint_base",
           "task_fingerprint", "fingerprinted", "make_chunks",
           "reuse", "remote_chunk", "AUTHORED_MAX_SHIFT", "AUTHORED_CLEARANCE", "MAX_NAME_BYTES"]
