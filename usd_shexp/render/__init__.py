"""``usd-shexp render``'s pxr-free side: a camera's frame shaded with SHE, split-sum and a reference.

One frame (:func:`usd_shexp.render.frame.render_frame`) is a G-buffer
rasterised once, two full-screen shading passes over it (SHE through the
exported decoder ``shexp.glsl``, split-sum through prefiltered cube chains)
and a per-pixel reference for a sample of the pixels (docs/render.md):

===================  ========================================================
``gl``               the headless EGL context, cube-map arrays, timed passes
``camera``           :class:`Camera`: view and projection; the framing default
``raster``           the G-buffer: world position, normal, material per pixel
``shading``          the SHE and split-sum programs (small glue over the bundle)
``cube_chains``      split-sum chains prefiltered from the probes' captures, as GL cube faces
``reference_pixels`` the sampled pixels' own captures and their GGX quadrature
``statistics``       relative MSE by material and by distance to the nearest probe
``images``           EXR and tone-mapped PNG frames, error images
``materials``        :class:`Specular`: the specular inputs a frame shades with (roughness, F0)
``frame``            :func:`render_frame`: the passes in order, timed, written at once
===================  ========================================================

Reading a stage (camera, scene, materials, probes) is :mod:`usd_shexp.usd.render_stage`.
"""
