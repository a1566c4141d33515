"""A USD stage as the capture side sees it: geometry, materials, dome lights.

===================  =========================================================
``scene_reader``     a stage as a :class:`usd_shexp.capture.scene.Scene` (world space, one time)
``material_reader``  UsdPreviewSurface / UsdUVTexture as Lambertian materials; their specular inputs
``dome``             the stage's DomeLights as distant environments in the stage frame
===================  =========================================================
"""
