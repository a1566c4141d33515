"""Writing a file atomically: into a temporary file beside it, then renamed over it.

Every output of usd-shexp (layers, captures, split-sum chains, journals,
reports, caches, previews) is written this way, so a reader never sees half
a file and an interrupted run leaves the old file, plus at most a temporary
``.<name>.<pid>.tmp<ext>`` beside it (the extension is kept, since USD and
OpenImageIO choose the format from it; :func:`usd_shexp.usd.bake.guard.remove_temporaries`
recognises the name).  ``os.replace`` is atomic on one file system, which the
temporary shares with the target.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator


def temporary_path(path: str | os.PathLike) -> str:
    """``<folder>/.<name>.<pid>.tmp<ext>``: the temporary file beside ``path`` (same extension)."""
    path = os.fspath(path)
    folder, name = os.path.split(path)
    return os.path.join(folder, f".{name}.{os.getpid()}.tmp{os.path.splitext(name)[1]}")


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path to write; on success it replaces ``path``, on any error it is deleted.

    The caller writes (and closes) the file inside the ``with`` block.
    """
    path = os.fspath(path)
    tmp = temporary_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)


__all__ = ["temporary_path", "atomic_path", "write_bytes", "write_text"]
