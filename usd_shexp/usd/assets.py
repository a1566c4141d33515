"""A stage's assets read through OpenUSD's asset resolution (``Ar``), so packages and studio resolvers work.

Every image usd-shexp reads from a stage -- dome and material textures,
captures, authored split-sum chains -- is named by its *resolved path*
(``Sdf.AssetPath.resolvedPath``: the stage's resolver and its context did
the ``Resolve``).  That name may be a plain file, a file inside a USDZ
package (``shot.usdz[textures/sky.exr]``) or whatever a studio resolver
returns.  :func:`read_asset` opens it with ``ArResolver.OpenAsset`` and is
the reader of :mod:`usd_shexp.envmap.image_file`: :func:`install` puts it
there, and importing :mod:`usd_shexp.usd` calls :func:`install`, so every
process that reads a stage (the bake's workers included, which import
:mod:`usd_shexp.usd.bake.worker`) reads images through ``Ar``.  A resolved
path that is a plain file is read in place, which is what the default
resolver's ``OpenAsset`` does.

``pxr`` is imported on first use, not at import (``usd_shexp.usd`` is
imported by ``--help``).
"""

from __future__ import annotations

from usd_shexp.envmap import image_file


def read_asset(resolved: str) -> tuple[bytes, str] | None:
    """``(bytes, extension)`` of the asset at the resolved path ``resolved``, or None when ``Ar`` cannot open it."""
    from pxr import Ar

    resolver = Ar.GetResolver()
    asset = resolver.OpenAsset(Ar.ResolvedPath(resolved))
    if asset is None:
        return None
    return asset.GetBuffer(), resolver.GetExtension(resolved)


def install() -> None:
    """Make :func:`read_asset` the reader of :mod:`usd_shexp.envmap.image_file` (idempotent)."""
    image_file.install_reader(read_asset)


__all__ = ["read_asset", "install"]
