"""What a bake refuses and what keeps it from leaving a mess: the output's checks, its lock, temporaries removed.

* :class:`BakeInputError` (CLI exit 2): the bake cannot start (unreadable
  stage, no probes, unwritable or locked output, bad options);
  :class:`BakeIOError`, a subclass: reading or writing failed mid-bake
  (:func:`io_message` words the ``OSError``).
* :func:`check_output`: the output is a ``.usda``/``.usdc``/``.usd`` file in a
  writable folder, not a directory and not a layer of the input stage.
* :class:`OutputLock`: ``.<output name>.lock`` next to the output layer and
  ``.<stem>_captures.lock`` for its captures folder (which ``X.usda`` and
  ``X.usdc`` would share), created exclusively (``O_CREAT | O_EXCL``) and
  holding the owner's pid, host, start time and output as JSON.  A second
  bake of the same output, or of another layer of the same stem, fails
  with a message that names the holder; a lock left by a process that no
  longer exists on this host (a bake killed with SIGKILL) is taken over.
* A captures folder belongs to one layer: its manifest :data:`MANIFEST`
  (``{"layer": "<output name>"}``) names it.  :func:`check_captures` refuses a
  bake whose captures folder belongs to another layer that is still beside
  it (a folder of an older bake, without a manifest, belongs to the one
  layer of its stem beside it); :func:`claim_captures` writes the manifest.
* :func:`remove_temporaries`: every file a bake writes goes to a temporary
  name first (``<name>.tmp<pid>...``) and is renamed into place; after an
  I/O failure (disk full, a read-only folder, a file-size limit) the
  temporaries under the bake's folders (captures, journal) are deleted,
  and the next bake of the output deletes those an interrupted one left
  (:func:`remove_leftovers`, once it holds the lock).
"""

from __future__ import annotations

import json
import os
import re
import socket
import time

from usd_shexp.atomic_write import write_text

#: File extensions of an output layer.
LAYER_EXTENSIONS = (".usda", ".usdc", ".usd")
#: The manifest in a captures folder: the output layer (file name) it belongs to.
MANIFEST = ".usd-shexp-captures.json"
_TEMPORARY = re.compile(r"\.tmp\d+|\.\d+\.tmp($|\.)")


class BakeInputError(Exception):
    """The bake cannot start: unreadable stage, no probes, unwritable output (CLI exit 2)."""


class BakeIOError(BakeInputError):
    """Reading or writing failed mid-bake (disk full, read-only folder): one line, exit 2, temporaries removed."""


def check_output(output_path: str, stage) -> str:
    """The absolute output path, or :class:`BakeInputError` (module doc); ``stage``: the opened input."""
    output = os.path.abspath(output_path)
    if os.path.splitext(output)[1].lower() not in LAYER_EXTENSIONS:
        raise BakeInputError(f"{output_path}: the output layer must end in {', '.join(LAYER_EXTENSIONS)}")
    used = {os.path.realpath(layer.realPath) for layer in stage.GetUsedLayers() if layer.realPath}
    if os.path.realpath(output) in used:
        raise BakeInputError(f"{output_path}: is a layer of the input stage; source layers are never modified")
    folder = os.path.dirname(output)
    try:
        os.makedirs(folder, exist_ok=True)
        probe_file = os.path.join(folder, f".usd-shexp-write-test.{os.getpid()}")
        with open(probe_file, "w"):
            pass
        os.unlink(probe_file)
    except OSError as exc:
        raise BakeInputError(f"{output_path}: cannot write the output layer there ({exc.strerror or exc})") from None
    if os.path.isdir(output):
        raise BakeInputError(f"{output_path}: is a directory")
    return output


def io_message(exc: OSError) -> str:
    """One line for an I/O failure: what failed on which file."""
    where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
    return f"{exc.strerror or exc}{where}"


class LockHeld(RuntimeError):
    """Another bake holds the output's lock; the message names it (pid, host, start)."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def captures_dir(output: str) -> str:
    """``<output stem>_captures``: the captures folder of the output layer ``output`` (absolute)."""
    return os.path.splitext(output)[0] + "_captures"


class OutputLock:
    """An exclusive lock on one output layer and its captures folder (module doc); a context manager.

    Two lock files, taken in this order: ``.<output name>.lock`` (the layer)
    and ``.<stem>_captures.lock`` (the captures folder, which ``X.usda``,
    ``X.usdc`` and ``X.usd`` would share).
    """

    def __init__(self, output: str):
        folder = os.path.dirname(output)
        self.path = os.path.join(folder, f".{os.path.basename(output)}.lock")
        self.captures_path = os.path.join(folder, f".{os.path.basename(captures_dir(output))}.lock")
        self.output = output
        self.held: list[str] = []

    def holder(self, path: str | None = None) -> dict | None:
        """A lock file's record (``pid``, ``host``, ``started``, ``output``), or None when there is none (or
        unreadable); ``path``: the layer's lock file by default."""
        try:
            with open(path or self.path) as fh:
                return json.load(fh)
        except (OSError, ValueError):
            return None

    def acquire(self) -> None:
        try:
            for path in (self.path, self.captures_path):
                self._take(path)
        except LockHeld:
            self.release()
            raise

    def _take(self, path: str) -> None:
        record = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
                  "output": self.output}
        for _ in range(3):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                other = self.holder(path)
                stale = other is None or (other.get("host") == record["host"] and not _alive(int(other.get("pid", -1))))
                if stale and (other is not None or self._old(path)):
                    try:
                        os.unlink(path)
                    except FileNotFoundError:
                        pass
                    continue
                who = (f"pid {other.get('pid')} on host {other.get('host')} since {other.get('started')}"
                       if other else "a process that is still writing its lock file")
                if path == self.path:
                    raise LockHeld(f"{self.output}: another bake of this output is running ({who}); wait for it, "
                                   f"or delete {path} if that process is gone") from None
                raise LockHeld(f"{self.output}: another bake writes {captures_dir(self.output)} ({who}, baking "
                               f"{(other or {}).get('output', 'a layer of the same name')}); wait for it, or delete "
                               f"{path} if that process is gone") from None
            with os.fdopen(fd, "w") as fh:
                json.dump(record, fh)
            self.held.append(path)
            return
        raise LockHeld(f"{self.output}: cannot take the lock {path}")

    @staticmethod
    def _old(path: str) -> bool:
        """An unreadable lock file older than 10 s is a leftover, not a bake starting up."""
        try:
            return time.time() - os.path.getmtime(path) > 10.0
        except OSError:
            return True

    def release(self) -> None:
        while self.held:
            path = self.held.pop()
            other = self.holder(path)
            if other is None or other.get("pid") == os.getpid():
                try:
                    os.unlink(path)
                except FileNotFoundError:
                    pass

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()
        return False


def _owners(output: str) -> list[str]:
    """The layers (file names) ``captures_dir(output)`` may belong to: its manifest's; for a folder an older
    bake left without one, every layer of the same stem beside it; [] for a new or unclaimed folder."""
    folder = captures_dir(output)
    try:
        with open(os.path.join(folder, MANIFEST)) as fh:
            return [str(json.load(fh)["layer"])]
    except FileNotFoundError:
        pass
    except (OSError, ValueError, KeyError, TypeError):
        return []  # a damaged manifest: the folder is taken over
    if not os.path.isdir(folder):
        return []
    stem = os.path.splitext(output)[0]
    return [os.path.basename(stem + ext) for ext in LAYER_EXTENSIONS if os.path.isfile(stem + ext)]


def check_captures(output: str) -> None:
    """:class:`BakeInputError` when the captures folder belongs to another layer still beside ``output``."""
    name, folder = os.path.basename(output), os.path.dirname(output)
    others = [o for o in _owners(output) if o != name and os.path.isfile(os.path.join(folder, o))]
    if others:
        raise BakeInputError(f"{output}: {captures_dir(output)} holds the captures of {others[0]} (the layer beside "
                             f"it); baking {name} would replace them: bake to another name, or delete {others[0]} "
                             "first")


def claim_captures(output: str) -> None:
    """Write the captures folder's manifest naming ``output`` (after :func:`check_captures`, under the lock)."""
    folder = captures_dir(output)
    os.makedirs(folder, exist_ok=True)
    write_text(os.path.join(folder, MANIFEST), json.dumps({"layer": os.path.basename(output)}))


def remove_leftovers(output: str, journal_folder: str) -> list[str]:
    """Temporary files an interrupted bake of ``output`` left (the lock is held: no other bake writes them)."""
    folder, name = os.path.split(output)
    own = re.compile(rf"^\.{re.escape(name)}\.\d+\.tmp")
    layer_temps = [os.path.join(folder, n) for n in os.listdir(folder) if own.match(n)]
    for path in layer_temps:
        try:
            os.unlink(path)
        except OSError:
            pass
    return layer_temps + remove_temporaries(captures_dir(output), journal_folder)


def remove_temporaries(*folders: str) -> list[str]:
    """Delete every temporary file (``*.tmp<pid>*``, ``*.<pid>.tmp``) under ``folders``; returns the paths removed."""
    removed = []
    for folder in folders:
        if not folder or not os.path.isdir(folder):
            continue
        for root, _, files in os.walk(folder):
            for name in files:
                if _TEMPORARY.search(name):
                    path = os.path.join(root, name)
                    try:
                        os.unlink(path)
                        removed.append(path)
                    except OSError:
                        pass
    return removed


__all__ = ["BakeInputError", "BakeIOError", "check_output", "io_message", "OutputLock", "LockHeld",
           "captures_dir", "check_captures", "claim_captures", "remove_leftovers", "remove_temporaries",
           "LAYER_EXTENSIONS", "MANIFEST"]
