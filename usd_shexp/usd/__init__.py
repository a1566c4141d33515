"""usd-shexp's OpenUSD code: everything here may import ``pxr``.

Call :func:`usd_shexp.plugins.register_plugins` before the first use of
``pxr.Usd`` so that the ``ShExpLightProbeAPI`` / ``ShExpProbeVolumeAPI``
schemas are known.  The stages of the pipeline, by module name
(docs/api.md, "Package layout"): ``stage_io`` opens a stage, ``probes``
finds its probes (the one finder), ``scene_reader`` reads its scene,
``probe_io`` is the one codec of probe data on prims (it alone names the
schema's attributes, ``probe_io.names``), ``bake*`` bake, ``validators`` /
``scene_checks`` check, ``validate*`` run ``usd-shexp validate``,
``inspect`` / ``usdview_plugin`` / ``export_stage`` look at baked probes.
"""
