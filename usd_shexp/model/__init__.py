"""The SHE model: what a probe *is* and how it is evaluated (pxr-free).

=================  ===========================================================
``sh``             real spherical harmonics, the von Mises-Fisher band attenuation
``brdf``           GGX terms and the directional-albedo (DFG) table (``dfg_table.npz``)
``probe``          :class:`ShExpProbe`: coefficients and their reconstruction
``p_lobe``         P's view-dependent direction and sharpening
``probe_lights``   a capture's brightest sources kept on the probe as disc lights
``disc_light``     what a renderer draws for one disc light through the GGX BRDF
``sampling``       sampling kernels shared by capture, fit, reference and split-sum
=================  ===========================================================

Where to change things: a new term of the model goes into ``probe`` (and its
fit into :mod:`usd_shexp.fitting`); the shader twin of ``probe.evaluate`` is
``usd_shexp/shaders/shexp.glsl``.
"""
