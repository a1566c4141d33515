"""usd-shexp: Spherical Harmonic Exponential glossy reflection probes for OpenUSD.

The package follows the pipeline.  Everything outside :mod:`usd_shexp.usd`
(and the commands) imports no ``pxr``; OpenImageIO and OpenColorIO are
imported only when a file or colour space is first used.

===============  =============================================================
``model/``       the SHE model: SH, BRDF and DFG table, :class:`ShExpProbe`, P's lobe, probe lights
``envmap/``      environments: lat-long and cube maps, colour spaces, compiled cube reads
``capture/``     capturing a scene at a point: scene, Embree tracer, ray-cast renderer, placement
``fitting/``     the fit: settings, samples, target tables, refinement, light separation
``baselines/``   exact quadrature and the split-sum chain engines ship
``qa/``          the QA protocol, thresholds, preview strips, the HTML report
``export/``      the engine bundle: probe buffer, DFG files (``shaders/``: the GLSL decoder)
``render/``      frames: a camera's view shaded with SHE, split-sum and a per-pixel reference (GL)
``usd/``         everything that touches USD: probes, scene reading, bake, validate, usdview
``commands/``    one module per sub-command, options only (``cli`` dispatches)
``settings``     settings stated once (default, bound and help text per field)
``atomic_write`` ``task_pool`` ``plugins``: writing files atomically, running tasks, finding the USD plugins
===============  =============================================================
"""

__version__ = "0.1.0"

from usd_shexp.envmap.environment import Environment
from usd_shexp.fitting.fit import fit
from usd_shexp.plugins import plugin_paths
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.baselines.reference import reflectance
from usd_shexp.baselines.splitsum import SplitSum

__all__ = ["Environment", "reflectance", "fit", "ShExpProbe", "SplitSum", "plugin_paths", "__version__"]
