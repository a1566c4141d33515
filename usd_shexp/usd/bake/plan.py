"""Planning a bake: which probes are captured how, where their captures go, and the chunks.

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
from dataclasses import asdict

import numpy as np

from usd_shexp import __version__
from usd_shexp.capture.placement import TOO_CLOSE
from usd_shexp.usd.bake.journal import chunk_fingerprint, file_digest, fingerprint
from usd_shexp.usd.bake.report import ProbeResult

#: an authored probe may be moved this fraction of the scene's size (bounding-box diagonal) off geometry
AUTHORED_MAX_SHIFT = 0.02
#: ... to at least this fraction of the scene's size from every surface
AUTHORED_CLEARANCE = 0.001
#: longest file name (bytes) a capture gets before it is shortened; leaves room for temporary suffixes
MAX_NAME_BYTES = 200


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
    """Capture mode and placement per site -> ``(tasks, dome_sites, failures)`` (module doc)."""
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
            tasks.append(
                {
                    "path": site.path,
                    "mode": m,
                    "position": position,
                    "moved_from": moved_from if m == "raycast" else None,
                    "source": site.capture,
                    "color_space": site.capture_color_space,
                    "capture_out": out,
                    "seed": probe_seed(seed, site.path),
                    "generated": site.generated,
                }
            )
    return tasks, dome_sites, failed


# -- fingerprints and chunks -----------------------------------------------------------
def fingerprint_base(options) -> dict:
    capture = {"size": options.capture_size, "bounces": options.bounces, "supersample": options.supersample,
               "seed": options.seed}
    base = {"version": __version__, "capture": capture, "fit": asdict(options.fit_settings())}
    if getattr(options, "separate_lights", "none") != "none":  # (fingerprints of unseparated bakes unchanged)
        base["separate"] = options.separate_lights
    return base


def task_fingerprint(task: dict, base: dict, scene_hash: str | None) -> str:
    """The probe's input fingerprint (see :mod:`usd_shexp.usd.bake.journal`)."""
    record = {**base, "path": task["path"], "mode": task["mode"], "position": list(task["position"])}
    if task["mode"] == "raycast":
        record["scene"] = scene_hash
    elif task["mode"] == "file":
        try:
            record["source"] = file_digest(task["source"])
        except OSError:
            return ""  # never matches: the capture fails and is reported
        record["color_space"] = task["color_space"]
    return fingerprint(record)


def make_chunks(tasks: list[dict], size: int) -> list[dict]:
    """Tasks sorted by prim path, cut into consecutive chunks of ``size`` (the last may be shorter)."""
    ordered = sorted(tasks, key=lambda t: t["path"])
    chunks = []
    for index, start in enumerate(range(0, len(ordered), size)):
        members = ordered[start : start + size]
        fp = chunk_fingerprint([t["fingerprint"] for t in members])
        for t in members:
            t["chunk"] = fp
        chunks.append({"index": index, "probes": members, "fingerprint": fp})
    return chunks


def reuse(chunk: dict, previous: dict, folder: str) -> bool:
    """Mark the chunk's probes whose earlier bake still holds; True when the whole chunk is re-usable.

    A probe holds when its fingerprint matches and its capture file exists;
    such probes become ``written`` (refit from the capture) unless every
    member holds with the same chunk fingerprint: then the coefficients
    themselves are re-used.
    """
    holds = []
    for t in chunk["probes"]:
        b = previous.get(t["path"])
        ok = (b is not None and b.fingerprint == t["fingerprint"] and b.capture == t["capture_rel"]
              and os.path.isfile(os.path.join(folder, b.capture)))
        holds.append(ok)
    if all(holds) and all(previous[t["path"]].chunk == chunk["fingerprint"] for t in chunk["probes"]):
        return True
    for t, ok in zip(chunk["probes"], holds):
        if ok:
            t["reused"] = "capture"
            t["mode"] = "written"
    return False


def remote_chunk(chunk: dict) -> dict:
    """The chunk as a farm worker needs it: re-used captures travel as bytes."""
    probes = []
    for t in chunk["probes"]:
        t = dict(t)
        if t["mode"] == "written":
            with open(t["capture_out"], "rb") as fh:
                t["capture_data"] = fh.read()
        probes.append(t)
    return {**chunk, "probes": probes, "remote": True}


__all__ = ["plan", "probe_seed", "capture_file", "file_name", "fingerprint_base", "task_fingerprint", "make_chunks",
           "reuse", "remote_chunk", "AUTHORED_MAX_SHIFT", "AUTHORED_CLEARANCE", "MAX_NAME_BYTES"]
