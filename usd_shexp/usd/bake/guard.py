"""What a bake refuses and what keeps it from leaving a mess: the output's checks, its lock, temporaries removed.

* :class:`BakeInputError` (CLI exit 2): the bake cannot start (unreadable
  stage, no probes, unwritable or locked output, bad options);
  :class:`BakeIOError`, a subclass: reading or writing failed mid-bake
  (:func:`io_message` words the ``OSError``).
* :func:`check_output`: the output is a ``.usda``/``.usdc``/``.usd`` file in a
  writable folder, not a directory and not a layer of the input stage.
* :class:`OutputLock`: ``.<output name>.lock`` next to the output layer,
  created exclusively (``O_CREAT | O_EXCL``) and holding the owner's pid,
  host and start time as JSON.  A second bake of the same output fails with
  a message that names the holder; a lock left by a process that no longer
  exists on this host (a bake killed with SIGKILL) is taken over.
* :func:`remove_temporaries`: every file a bake writes goes to a temporary
  name first (``<name>.tmp<pid>...``) and is renamed into place; after an
  I/O failure (disk full, a read-only folder, a file-size limit) the
  temporaries under the bake's folders (captures, journal) are deleted.
"""

from __future__ import annotations

import json
import os
import re
import socket
import time

#: File extensions of an output layer.
LAYER_EXTENSIONS = (".usda", ".usdc", ".usd")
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


class OutputLock:
    """An exclusive lock on one output layer (module doc); a context manager."""

    def __init__(self, output: str):
        self.path = os.path.join(os.path.dirname(output), f".{os.path.basename(output)}.lock")
        self.output = output
        self.held = False

    def holder(self) -> dict | None:
        """The lock file's record (``pid``, ``host``, ``started``), or None when there is none (or unreadable)."""
        try:
            with open(self.path) as fh:
                return json.load(fh)
        except (OSError, ValueError):
            return None

    def acquire(self) -> None:
        record = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                other = self.holder()
                stale = other is None or (other.get("host") == record["host"] and not _alive(int(other.get("pid", -1))))
                if stale and (other is not None or self._old()):
                    try:
                        os.unlink(self.path)
                    except FileNotFoundError:
                        pass
                    continue
                who = (f"pid {other.get('pid')} on host {other.get('host')} since {other.get('started')}"
                       if other else "a process that is still writing its lock file")
                raise LockHeld(f"{self.output}: another bake of this output is running ({who}); wait for it, "
                               f"or delete {self.path} if that process is gone") from None
            with os.fdopen(fd, "w") as fh:
                json.dump(record, fh)
            self.held = True
            return
        raise LockHeld(f"{self.output}: cannot take the lock {self.path}")

    def _old(self) -> bool:
        """An unreadable lock file older than 10 s is a leftover, not a bake starting up."""
        try:
            return time.time() - os.path.getmtime(self.path) > 10.0
        except OSError:
            return True

    def release(self) -> None:
        if self.held:
            self.held = False
            other = self.holder()
            if other is None or other.get("pid") == os.getpid():
                try:
                    os.unlink(self.path)
                except FileNotFoundError:
                    pass

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()
        return False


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
           "remove_temporaries", "LAYER_EXTENSIONS"]
