"""Writing an output folder all at once: :func:`staged_folder`.

Files are written into a temporary folder on the same file system and then
published:

* the output folder does not exist: the temporary folder (a hidden sibling)
  is renamed to it, so its content appears at once or not at all;
* it exists: each file is renamed over its namesake (each file atomic), in the
  order given (callers put the manifest last, so a reader that finds the new
  manifest finds the new data beside it).

On any error the temporary folder is removed and the output is untouched.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from typing import Iterator


@contextmanager
def staged_folder(output: str, order: tuple[str, ...] = ()) -> Iterator[str]:
    """Yield a temporary folder; on normal exit publish its files into ``output``.

    ``order``: file names to publish last, in this order (others first,
    sorted).  Raises ``OSError`` with a message naming ``output`` when it
    cannot be written (a file in the way, no permission, ...).
    """
    output = os.path.abspath(output)
    parent, name = os.path.split(output)
    if os.path.exists(output) and not os.path.isdir(output):
        raise OSError(f"{output}: exists and is not a folder")
    exists = os.path.isdir(output)
    try:
        os.makedirs(parent, exist_ok=True)
        tmp = os.path.join(output if exists else parent, f".{name}.export-{os.getpid()}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        os.mkdir(tmp)
    except OSError as exc:
        raise OSError(f"{output}: cannot write the output folder: {exc.strerror or exc}") from None
    try:
        yield tmp
        if not exists:
            os.rename(tmp, output)
            return
        names = sorted(set(os.listdir(tmp)) - set(order)) + [n for n in order if os.path.exists(os.path.join(tmp, n))]
        for n in names:
            os.replace(os.path.join(tmp, n), os.path.join(output, n))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


__all__ = ["staged_folder"]
