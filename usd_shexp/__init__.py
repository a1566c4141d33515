"""usd-shexp: Spherical Harmonic Exponential glossy reflection probes for OpenUSD.

The maths core (this package's top-level modules) imports no ``pxr``; USD
code lives in :mod:`usd_shexp.usd` and the commands in :mod:`usd_shexp.commands`.
"""

__version__ = "0.1.0"

from .probe import ShExpProbe

__all__ = ["Environment", "reflectance", "fit", "ShExpProbe", "SplitSum", "plugin_paths", "__version__"]


def __getattr__(name):  # lazy: keep `import usd_shexp` light for plugin hosts
    if name == "Environment":
        from .environment import Environment

        return Environment
    if name == "reflectance":
        from .reference import reflectance

        return reflectance
    if name == "fit":
        from .fit import fit

        return fit
    if name == "plugin_paths":
        from .plugins import plugin_paths

        return plugin_paths
    if name == "SplitSum":
        from .splitsum import SplitSum

        return SplitSum
    raise AttributeError(f"module 'usd_shexp' has no attribute {name!r}")
