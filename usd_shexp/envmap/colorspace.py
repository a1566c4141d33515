"""Colour conversion through OpenColorIO's built-in studio config.

Names accepted: USD colour-space tokens (``lin_rec709_scene``,
``lin_ap1_scene``, ``srgb_rec709_scene``, ...), which the OCIO studio config
carries as aliases, any other colour-space name or alias of that config, and
``UsdUVTexture``'s ``sourceColorSpace`` values ``sRGB`` and ``raw``.
``raw``/``data`` mean "no conversion".
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: The working space of every radiance the project computes.
WORKING_SPACE = "lin_rec709_scene"
BUILTIN_CONFIG = "ocio://studio-config-latest"
_NO_CONVERSION = {"raw", "data", "none"}
_ALIASES = {"srgb": "srgb_rec709_scene"}


class ColorSpaceError(ValueError):
    """An unknown colour-space name."""


@lru_cache(maxsize=1)
def _config():
    import PyOpenColorIO as ocio

    return ocio.Config.CreateFromFile(BUILTIN_CONFIG)


def canonical_name(name: str) -> str | None:
    """The config's colour-space name for ``name``; None for raw data.

    Raises :class:`ColorSpaceError` for names the config does not know.
    """
    key = str(name).strip()
    if key.lower() in _NO_CONVERSION:
        return None
    key = _ALIASES.get(key.lower(), key)
    cs = _config().getColorSpace(key)
    if cs is None:
        raise ColorSpaceError(
            f"unknown colour space {name!r}: not a USD colour-space token or a name in OpenColorIO's {BUILTIN_CONFIG}"
        )
    return cs.getName()


def is_known(name: str) -> bool:
    """True when :func:`canonical_name` accepts ``name``."""
    try:
        canonical_name(name)
    except ColorSpaceError:
        return False
    return True


@lru_cache(maxsize=32)
def _processor(src: str, dst: str):
    return _config().getProcessor(src, dst).getDefaultCPUProcessor()


def convert(rgb: np.ndarray, source: str, target: str = WORKING_SPACE) -> np.ndarray:
    """Convert ``[..., 3]`` RGB from ``source`` to ``target``; returns float32.

    Identity when either side is raw data or both name the same space.
    """
    src, dst = canonical_name(source), canonical_name(target)
    out = np.ascontiguousarray(rgb, dtype=np.float32).copy()
    if src is None or dst is None or src == dst:
        return out
    flat = out.reshape(-1, 3)
    _processor(src, dst).applyRGB(flat)
    return flat.reshape(out.shape)
