"""Distant radiance on the sphere: environments, their maps and their files (pxr-free).

==================  ==========================================================
``environment``     :class:`Environment`: a lat-long or cube map, loaded through OpenImageIO
``image_file``      image files by name: a plain file or an asset whose bytes the usd side's reader gives
``cubemap``         cube-map geometry in the OpenEXR ``envmap=cube`` convention
``latlong``         lat-long geometry in the OpenEXR / UsdLux DomeLight convention
``exr_file``        OpenEXR files encoded byte for byte here (a full disk raises, never hangs)
``colorspace``      colour conversion through OpenColorIO's built-in config
``cube_kernels``    compiled cube reads: seamless bilinear, trilinear, lat-long resampling both ways
``capture_cache``   on-disk cache of arrays derived from a capture's pixels
==================  ==========================================================
"""
