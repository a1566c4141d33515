"""Opening a user's stage the way every usd-shexp command does."""

from __future__ import annotations

import os


def open_stage(path: str, error: type[Exception] = ValueError):
    """Open ``path`` with every payload loaded, or raise ``error`` naming the file.

    ``error`` is the caller's input-error type (its commands map it to exit 2).
    """
    from pxr import Tf, Usd

    if os.path.isdir(path):
        raise error(f"{path}: is a directory, not a stage file")
    if not os.path.isfile(path):
        raise error(f"{path}: no such stage file")
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise error(f"{path}: cannot open the stage: {str(exc).strip()}") from None
    if stage is None:
        raise error(f"{path}: cannot open the stage")
    return stage
