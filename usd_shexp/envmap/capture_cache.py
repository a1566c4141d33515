"""On-disk cache of arrays derived from a capture's pixels.

What a preview computes per capture and is worth keeping between runs (the
exact reference terms over the sphere pixels, the prefiltered split-sum
levels) depends only on the capture's *content* and a few settings, so it
is cached under a key of::

    sha256(FORMAT, code fingerprint, kind, sorted settings, content hash)
    content hash = sha256(layout, shape, float32 pixels)    (:func:`content_hash`)

Identical captures (dome-only probes, a capture copied under another name)
share an entry; a changed capture, setting or computing module misses (the
code fingerprint hashes the source of the modules that compute the
values, :data:`CODE_MODULES`).  A hit returns the very arrays that were
stored, so cached and fresh results are bit-identical.

Location: ``$USD_SHEXP_CACHE_DIR``, else ``$XDG_CACHE_HOME/usd-shexp``, else
``~/.cache/usd-shexp``; one ``<key>.npz`` per entry, written atomically
(temporary file, then rename).  An entry that cannot be read is treated as
missing.  Deleting the folder is always safe.  An :class:`ArrayCache` with
``root=None`` keeps entries in memory only (identical captures within one
run still share the work).  This module imports no ``pxr``.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import warnings
import zipfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from usd_shexp.atomic_write import atomic_path

#: Bumped when the layout of an entry changes.
FORMAT = 1
#: Modules whose source determines cached values (their hash is part of every key).
CODE_MODULES = (
    "usd_shexp.envmap.environment",
    "usd_shexp.envmap.cubemap",
    "usd_shexp.envmap.latlong",
    "usd_shexp.model.brdf",
    "usd_shexp.baselines.splitsum",
    "usd_shexp.baselines.prefilter_kernel",
    "usd_shexp.envmap.cube_kernels",
    "usd_shexp.baselines.reference",
    "usd_shexp.baselines.quadrature_kernel",
    "usd_shexp.qa.protocol",
    "usd_shexp.qa.preview_captures",
)


def default_dir() -> Path:
    """``$USD_SHEXP_CACHE_DIR``, else ``$XDG_CACHE_HOME/usd-shexp``, else ``~/.cache/usd-shexp``."""
    if os.environ.get("USD_SHEXP_CACHE_DIR"):
        return Path(os.environ["USD_SHEXP_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "usd-shexp"


def content_hash(env) -> str:
    """sha256 (hex) of an environment's layout, shape and float32 pixels."""
    data = np.ascontiguousarray(env.data, dtype=np.float32)
    return hashlib.sha256(f"{env.layout}:{data.shape}".encode() + data.tobytes()).hexdigest()


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """sha256 (hex) of the source files of :data:`CODE_MODULES`."""
    h = hashlib.sha256()
    for name in CODE_MODULES:
        h.update(name.encode())
        h.update(Path(importlib.import_module(name).__file__).read_bytes())
    return h.hexdigest()


class ArrayCache:
    """Named arrays per key, in memory and (with a ``root``) in ``root/<key>.npz``."""

    def __init__(self, root: str | os.PathLike | None = None):
        self.root = None if root is None else Path(root)
        self._memory: dict[str, dict[str, np.ndarray]] = {}
        self.hits = self.misses = 0

    def key(self, kind: str, content: str, **settings) -> str:
        """The key of ``kind`` data of the capture with :func:`content_hash` ``content``."""
        text = json.dumps([FORMAT, code_fingerprint(), kind, sorted(settings.items()), content])
        return hashlib.sha256(text.encode()).hexdigest()

    def path(self, key: str) -> Path | None:
        return None if self.root is None else self.root / f"{key}.npz"

    def load(self, key: str) -> dict[str, np.ndarray] | None:
        """The arrays stored under ``key``, or None (missing or unreadable)."""
        found = self._memory.get(key)
        if found is None and self.root is not None:
            try:
                with np.load(self.path(key), allow_pickle=False) as npz:
                    found = {name: npz[name] for name in npz.files}
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
                found = None
            if found is not None:
                self._memory[key] = found
        if found is None:
            self.misses += 1
        else:
            self.hits += 1
        return found

    def store(self, key: str, arrays: dict[str, np.ndarray]) -> None:
        """Keep ``arrays`` under ``key`` (on disk atomically; a disk that refuses gives a warning)."""
        arrays = {name: np.asarray(a) for name, a in arrays.items()}
        self._memory[key] = arrays
        if self.root is None:
            return
        target = self.path(key)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            with atomic_path(target) as tmp:
                np.savez(tmp, **arrays)
        except OSError as exc:
            warnings.warn(f"usd-shexp cache {self.root}: cannot write an entry ({exc}); going on without it",
                          stacklevel=2)


__all__ = ["FORMAT", "CODE_MODULES", "ArrayCache", "content_hash", "code_fingerprint", "default_dir"]
