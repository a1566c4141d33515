"""Shared test set-up: usd-shexp's USD plugins are registered before any test uses pxr.

OpenUSD builds its schema registry once per process, so registration must
come before the first stage is opened (see usd_shexp/plugins.py).
"""

from pathlib import Path

from usd_shexp.plugins import register_plugins

register_plugins()

#: Real USD stages from a public asset repository, beside the checkout in CI
#: (``../shared/assets``).  Not ours to redistribute (CC BY-SA textures): tests
#: that need them skip, saying so, where a clone has none.
SHARED_ASSETS = Path(__file__).resolve().parents[2] / "shared" / "assets"
