"""The capture step: each probe's environment as a half-float OpenEXR cube map, and what the fit sees of it.

* :func:`capture_probe` (in the workers): one :class:`usd_shexp.usd.bake.plan.ProbeTask`'s
  capture by its mode: ``raycast`` (the worker's
  :class:`usd_shexp.capture.raycast.CaptureRenderer`), ``file`` (the authored
  image resampled to a cube) or ``written`` (an existing capture: re-used
  by an incremental rebake, converted by ``--separate-lights``, or the
  dome's).  It is written (:func:`write_capture`: bytes encoded here by
  :mod:`usd_shexp.envmap.exr_file` and written by Python, so a full disk
  raises ``OSError`` instead of hanging) and the fit sees the capture
  exactly as it is stored: the pixels rounded to half floats as the file
  holds them (:func:`stored`, bit for bit what reading the file back
  gives, without the read), or the file itself for a ``written`` one.
  With it comes the file's sha256 (:func:`capture_digest`), which the
  layer records per probe (``customData["usdShExp"]["captureSha256"]``):
  ``validate`` and ``--incremental`` tell by it that a capture is the one
  the probe was fitted from.
* :func:`capture_dome` (in the client): the stage's dome as one shared
  capture, :data:`DOME_CAPTURE`, fitted alone in its own chunk.
* A farm worker sends captures back as bytes (:func:`read_capture_bytes`);
  the client checks them (:func:`check_capture_bytes`) before writing.

No pxr here: workers run it with the pickled scene.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import numpy as np

from usd_shexp.atomic_write import write_bytes
from usd_shexp.envmap.environment import Environment
from usd_shexp.usd.bake.journal import chunk_fingerprint, file_digest, fingerprint
from usd_shexp.usd.bake.plan import Chunk, ProbeTask
from usd_shexp.usd.sublayer import relative

#: Name of the shared dome capture in the captures folder ('-' never occurs in a prim name).
DOME_CAPTURE = "dome-environment.exr"
#: The first four bytes of every OpenEXR file.
EXR_MAGIC = b"\x76\x2f\x31\x01"


@dataclass(frozen=True)
class CaptureSettings:
    """How captures are made: cube ``face_size`` (texels), diffuse ``bounces``, ``supersample`` rays per texel edge."""

    face_size: int
    bounces: int
    supersample: int


def capture_probe(task: ProbeTask, target: str, renderer, settings: CaptureSettings) -> tuple[Environment, str]:
    """Write ``task``'s capture to ``target`` (a half-float EXR cube map): ``(the environment the fit sees,
    the file's sha256 hex)``.

    ``renderer``: the worker's ray caster (ray-cast tasks only).
    """
    if task.mode == "raycast":
        faces = renderer.capture(np.asarray(task.position), settings.face_size, settings.bounces,
                                 settings.supersample, task.seed)
        env = Environment.from_cube(faces)
    elif task.mode == "file":
        env = Environment.load(task.source, color_space=task.color_space).to_cube(settings.face_size)
    elif task.mode == "written":
        if task.capture_data is not None:
            write_bytes(target, task.capture_data)
        return Environment.load(target), file_digest(target)
    else:
        raise ValueError(f"unknown capture mode {task.mode!r}")
    digest = write_capture(env, target)
    return stored(env, target), digest


def capture_dome(dome_env: Environment, dome_sites: list, base: dict, captures_dir: str, face_size: int,
                 index: int) -> Chunk:
    """Write the dome's capture (``face_size`` cube) and give the chunk that fits it, number ``index``.

    ``dome_env``: the stage's dome as the probes see it (after
    ``--separate-lights``); ``dome_sites``: the dome probes (the first names
    the task; its fit goes to all); ``base``: :func:`usd_shexp.usd.bake.plan.fingerprint_base`.
    """
    out = os.path.join(captures_dir, DOME_CAPTURE)
    fp = fingerprint({**base, "mode": "dome", "dome": write_capture(dome_env.to_cube(face_size), out)})
    task = ProbeTask(path=dome_sites[0].path, mode="written", planned_mode="dome", position=None, capture_out=out,
                     capture_rel=relative(out, os.path.dirname(captures_dir)), generated=dome_sites[0].generated,
                     fingerprint=fp)
    return Chunk(index, (task,), chunk_fingerprint([fp]), dome=True)


def write_capture(env: Environment, path: str) -> str:
    """Half-float OpenEXR cube map, atomically (a temporary file renamed); the file's sha256 hex.

    The bytes are :meth:`Environment.to_exr`'s, written by Python: a full disk
    or a file-size limit raises ``OSError`` (module doc).
    """
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    data = env.to_exr("half")
    write_bytes(path, data)
    return capture_digest(data)


def capture_digest(data: bytes) -> str:
    """sha256 hex of a capture file's bytes (what the layer records; :func:`usd_shexp.usd.bake.journal.file_digest`
    of the file)."""
    return hashlib.sha256(data).hexdigest()


def check_capture_bytes(data: bytes, what: str) -> bytes:
    """``data`` if it looks like a whole OpenEXR file, else :class:`OSError` naming ``what``."""
    if len(data) < 8 or data[:4] != EXR_MAGIC:
        raise OSError(f"{what}: the capture is not an OpenEXR file ({len(data)} bytes, starting {data[:8]!r})")
    return data


def read_capture_bytes(path: str) -> bytes:
    """The bytes of the capture file ``path`` (a farm worker sends them back), checked whole."""
    with open(path, "rb") as fh:
        data = fh.read()
    size = os.path.getsize(path)
    if len(data) != size:
        raise OSError(f"{path}: read {len(data)} of the capture's {size} bytes")
    return check_capture_bytes(data, path)


def stored(env: Environment, path: str) -> Environment:
    """``Environment.load(path)`` of the half-float cube :func:`write_capture` wrote from ``env``, without the read.

    The file holds ``env``'s pixels as numpy's float32 -> float16 (round to
    nearest even, with half's subnormals and overflow to infinity:
    :mod:`usd_shexp.envmap.exr_file` encodes them so), so float16 -> float32
    here gives bit for bit the pixels a read of the file gives.  A cube whose half values ``load`` would reject or change (an
    overflow to infinity, a negative pixel) is read from the file, so the
    error or warning is the file's.
    """
    with np.errstate(over="ignore"):
        data = env.data.astype(np.float16).astype(np.float32)
    if not np.isfinite(data).all() or (data < 0).any():
        return Environment.load(path)
    return Environment(data, env.layout, path)


__all__ = ["CaptureSettings", "capture_probe", "capture_dome", "write_capture", "capture_digest", "check_capture_bytes",
           "read_capture_bytes", "stored", "DOME_CAPTURE", "EXR_MAGIC"]
