"""What SHE is measured against: exact quadrature and the split-sum chain engines ship (pxr-free).

=====================  =======================================================
``reference``          ground-truth reflectance by quadrature over an environment's texels
``quadrature_kernel``  the reference's texel-quadrature inner loop (compiled)
``splitsum``           :class:`SplitSum`: the prefiltered cube chain and DFG lookup [Karis 2013]
``prefilter_kernel``   one prefiltered split-sum level (compiled)
=====================  =======================================================
"""
