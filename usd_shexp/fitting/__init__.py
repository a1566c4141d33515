"""Fitting SHE coefficients to an environment (pxr-free).

====================  ========================================================
``fit``               :func:`fit` / :class:`Fitter`: log-space least squares, then refinement
``fit_settings``      :class:`FitSettings`: every setting of the fit, and the presets
``fit_samples``       the probe-independent sample set and its quadrature weights
``target_tables``     the exact targets as a few dense products, built once
``refine``            batched Levenberg-Marquardt on the linear-space error
``refine_kernels``    refine's element-wise passes and small solves (compiled)
``light_separation``  splitting a capture's peaks off as analytic lights before the fit
``working_capture``   a lat-long reduced once to the fit's cube, its peaks from the lat-long's texels
====================  ========================================================

What does not depend on the probe (samples, design matrices, target tables)
is built once per :class:`Fitter` and shared by every probe it fits.
"""
