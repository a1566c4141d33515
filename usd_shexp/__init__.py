"""usd-shexp: Spherical Harmonic Exponential glossy reflection probes for OpenUSD.

The maths core (this package's top-level modules) imports no ``pxr``; USD
code lives in :mod:`usd_shexp.usd` and the commands in :mod:`usd_shexp.commands`.
OpenImageIO and OpenColorIO are imported only when a file or colour space is
first used.
"""

__version__ = "0.1.0"

from .environment import Environment
from .fit import fit  # binds the function over the submodule of the same name
from .plugins import plugin_paths
from .probe import ShExpProbe
from .reference import reflectance
from .splitsum import SplitSum

__all__ = ["Environment", "reflectance", "fit", "ShExpProbe", "SplitSum", "plugin_paths", "__version__"]
