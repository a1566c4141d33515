"""Capturing a scene's radiance at a point: the ray caster and what it needs (pxr-free).

==================  ==========================================================
``scene``           :class:`Scene`: triangle meshes, materials and lights in world space
``tracer``          Embree ray casting (the :class:`Tracer`) and shared sampling helpers
``embree_packets``  Embree's 8-wide ray packets on the library embreex ships (compiled)
``raycast``         :class:`CaptureRenderer`: a cube capture of a scene at a point
``irradiance``      the probe-independent lighting solve the renderer shades with
``hit_shading``     the per-ray shading pass of a capture (compiled)
``placement``       where a probe may sit: inside / too-close queries and relocation
==================  ==========================================================

Reading a USD stage into a :class:`Scene` is :mod:`usd_shexp.usd.scene`.
"""
