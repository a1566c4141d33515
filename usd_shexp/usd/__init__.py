"""usd-shexp's OpenUSD code: everything here may import ``pxr``.

Call :func:`usd_shexp.plugins.register_plugins` before the first use of
``pxr.Usd`` so that the ``ShExpLightProbeAPI`` / ``ShExpProbeVolumeAPI``
schemas are known; :mod:`usd_shexp.usd.probe_io` maps a `ShExpProbe` onto a
prim and holds the schema's token names (``probe_io.names``).
"""
