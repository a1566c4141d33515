"""usd-shexp's OpenUSD code: everything here may import ``pxr``.

Call :func:`usd_shexp.plugins.register_plugins` before the first use of
``pxr.Usd`` so that the ``ShExpLightProbeAPI`` / ``ShExpProbeVolumeAPI``
schemas are known.  Importing this package makes OpenUSD's asset resolution
the way :mod:`usd_shexp.envmap.image_file` opens names that are not plain
files (:mod:`usd_shexp.usd.assets`).

==================  ==========================================================
``stage_io``        opening a user's stage the way every command does
``assets``          reading a stage's images through ``Ar`` (USDZ packages, studio resolvers)
``stage_files``     the files a stage uses, which no command writes over unless told to
``probes``          finding a stage's probes: authored prims and probe-volume grids
``probe_io``        the one codec of probe data on prims (it alone names the attributes)
``scene/``          the stage as the capture side sees it: meshes, materials, domes
``bake/``           ``usd-shexp bake``: plan, capture, separate, fit, write
``validate/``       ``usd-shexp validate``: checks, reflection QA, report, fixes
``validators``      the checks as OpenUSD's validator plugin loads them (the plugin's module)
``export_stage``    ``usd-shexp export``: a stage's probes as an engine bundle
``render_stage``    ``usd-shexp render``: a camera's frame of a baked stage (-> ``usd_shexp/render/``)
``inspect``         looking at a stage's probes: statistics, previews
``usdview_plugin``  the usdview "SHE Probes" menu (the plugin's module)
``sublayer``        a new layer over a stage (the bake's layer, ``--fix``'s layer)
``diagnostics``     a command's warnings grouped by cause, one line each
==================  ==========================================================
"""

from usd_shexp.usd import assets as _assets

_assets.install()
