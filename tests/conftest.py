"""Shared test set-up: usd-shexp's USD plugins are registered before any test uses pxr.

OpenUSD builds its schema registry once per process, so registration must
come before the first stage is opened (see usd_shexp/plugins.py).
"""

from usd_shexp.plugins import register_plugins

register_plugins()
