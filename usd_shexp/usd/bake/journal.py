"""Incremental bakes: per-probe input fingerprints and the journal of finished chunks.

Fingerprint of a probe (:func:`fingerprint`): the sha256 of a canonical JSON
record of everything its coefficients depend on: tool version, prim path
(the capture seed derives from it), capture mode, world position (exact
float repr), capture settings (face, bounces, supersample, seed), the
scene's content hash (ray-cast) or the authored image's bytes and colour
space (file), and the complete fit settings.  The fingerprint of a chunk
(:func:`chunk_fingerprint`) hashes its members' fingerprints in order, since
a fit's bits depend on the batch it is fitted in.  A capture is re-used only
when it is intact (:func:`intact_capture`: the sha256 the earlier bake
recorded, or, before digests were recorded, a whole read).

The journal is a folder next to the output layer, ``.<output name>.journal/``,
with one JSON file per finished chunk, written atomically (temp file +
rename) as soon as the chunk is back.  The final layer appears only by its
own rename at the end of a bake, which then deletes the journal; an
interrupted bake (Ctrl-C, a killed worker) leaves the previous output as it
was plus the journal, which ``--incremental`` consumes.  Float32
coefficients survive JSON exactly (:meth:`ShExpProbe.to_dict`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import warnings
from dataclasses import dataclass

from usd_shexp.atomic_write import write_text
from usd_shexp.envmap.environment import Environment
from usd_shexp.model.probe import ShExpProbe

#: The record entry (journal, and the layer's per-probe ``customData["usdShExp"]``) holding the sha256 hex of
#: the capture file the probe was fitted from.
CAPTURE_DIGEST = "captureSha256"


def fingerprint(record: dict) -> str:
    """sha256 hex of ``record`` as canonical JSON (sorted keys, exact float repr)."""
    return hashlib.sha256(json.dumps(record, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def chunk_fingerprint(fingerprints: list[str]) -> str:
    """sha256 hex of a chunk's member fingerprints, in chunk order."""
    return hashlib.sha256("\n".join(fingerprints).encode()).hexdigest()


def intact_capture(path: str, digest: str | None) -> str | None:
    """The sha256 hex of the capture file ``path`` if an earlier bake's probe can re-use it, else None.

    It can when the file is the one that probe was fitted from (its recorded
    ``digest``) or, where none is recorded (a layer baked before digests
    were), when it reads whole as an environment; a missing, unreadable,
    damaged or replaced file is captured again.
    """
    try:
        with open(path, "rb") as fh:
            found = hashlib.sha256(fh.read()).hexdigest()
    except OSError:
        return None
    if digest is not None:
        return found if found == digest else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Environment.load(path)
    except (ValueError, OSError):
        return None
    return found


def file_digest(path: str) -> str:
    """sha256 hex of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class Baked:
    """A baked probe, as the journal and the layer hold it: its fingerprints, coefficients and capture.

    ``fingerprint`` / ``chunk``: the probe's and its chunk's input
    fingerprints; ``capture``: the capture file relative to the layer;
    ``local_position``: for a generated probe of a volume, the
    ``xformOp:translate`` of its new ``def Xform`` (None otherwise; the
    journal does not keep it); ``capture_digest``: the capture file's sha256
    hex (None in layers baked before it was recorded).
    """

    path: str
    fingerprint: str
    chunk: str
    probe: ShExpProbe
    capture: str | None
    local_position: tuple | None = None
    capture_digest: str | None = None


def journal_dir(output: str) -> str:
    """``.<output name>.journal`` in the output's folder."""
    return os.path.join(os.path.dirname(output), f".{os.path.basename(output)}.journal")


class Journal:
    """The finished chunks of a bake in progress (see the module docstring)."""

    def __init__(self, output: str):
        self.folder = journal_dir(output)

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)

    def write(self, index: int, chunk_fp: str, baked: list[Baked]) -> None:
        """Record one finished chunk atomically (``chunk-<index>-<fp>.json``)."""
        os.makedirs(self.folder, exist_ok=True)
        name = f"chunk-{index:06d}-{chunk_fp[:16]}.json"
        records = [
            {"path": b.path, "fingerprint": b.fingerprint, "chunk": b.chunk, "capture": b.capture,
             CAPTURE_DIGEST: b.capture_digest, "probe": b.probe.to_dict()}
            for b in baked
        ]
        write_text(os.path.join(self.folder, name), json.dumps({"chunk": chunk_fp, "probes": records}))

    def chunk_count(self) -> int:
        """How many finished chunks the journal holds (0 when there is none)."""
        if not os.path.isdir(self.folder):
            return 0
        return sum(1 for n in os.listdir(self.folder) if n.startswith("chunk-") and n.endswith(".json"))

    def load(self) -> dict[str, Baked]:
        """Every journaled probe by prim path (unreadable files are ignored: a rebake redoes them)."""
        found: dict[str, Baked] = {}
        if not os.path.isdir(self.folder):
            return found
        for name in sorted(os.listdir(self.folder)):
            if not (name.startswith("chunk-") and name.endswith(".json")):
                continue
            try:
                with open(os.path.join(self.folder, name)) as fh:
                    data = json.load(fh)
                for r in data["probes"]:
                    found[r["path"]] = Baked(r["path"], r["fingerprint"], r["chunk"], ShExpProbe.from_dict(r["probe"]),
                                             r["capture"], capture_digest=r.get(CAPTURE_DIGEST))
            except (OSError, ValueError, KeyError, TypeError):
                continue
        return found


__all__ = ["CAPTURE_DIGEST", "fingerprint", "chunk_fingerprint", "file_digest", "intact_capture", "Baked", "Journal", "journal_dir"]
