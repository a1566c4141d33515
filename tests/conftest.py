"""Shared test set-up: usd-shexp's USD plugins are registered before any test uses pxr.

OpenUSD builds its schema registry once per process, so registration must
come before the first stage is opened (see usd_shexp/plugins.py).
"""

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from usd_shexp.plugins import register_plugins

register_plugins()

#: Real USD stages from a public asset repository, beside the checkout in CI
#: (``../shared/assets``).  Not ours to redistribute (CC BY-SA textures): tests
#: that need them skip, saying so, where a clone has none.
SHARED_ASSETS = Path(__file__).resolve().parents[2] / "shared" / "assets"


@contextlib.contextmanager
def small_tmpfs(folder: Path, size: str):
    """A tmpfs of ``size`` (e.g. ``"64k"``) mounted at ``folder`` for the block (root on Linux only: the test
    skips, saying why, elsewhere); the disk-full tests fill it."""
    if not sys.platform.startswith("linux") or os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root on Linux")
    folder.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], capture_output=True,
                             text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)
