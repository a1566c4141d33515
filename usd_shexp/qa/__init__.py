"""Quality assurance and inspection: the protocol, its thresholds and its pictures (pxr-free).

====================  ========================================================
``protocol``          method.md's QA protocol: sphere renders against exact quadrature
``thresholds``        when a stage's reflection QA counts as failed
``preview``           sphere strips of probes across roughness, as one PNG
``preview_captures``  a preview's per-capture work (reference terms, split-sum), cached
``canvas``            the pictures' drawing surface: tiles, measured labels that never overlap
``report_html``       the HTML report of ``usd-shexp validate --report``
====================  ========================================================

Reading probes off a stage for these is :mod:`usd_shexp.usd.inspect` and
:mod:`usd_shexp.usd.validate`.
"""
