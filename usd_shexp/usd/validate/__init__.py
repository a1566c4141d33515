"""``usd-shexp validate``'s library side: checks, reflection QA, thresholds, fixes.

=================  ===========================================================
``run``            :func:`validate_stage`: the checks, the reflection QA, the verdict
``check_runner``   which validators run and how their errors become findings
``scope``          which core findings count by default: what touches the probes or the bake's input
``registration``   usd-shexp's checks registered with ``UsdValidation``
``findings``       :class:`Finding`: one finding, as every check reports it
``scene_checks``   where probes sit and what they read: prim types, positions, files, volumes, domes
``light_checks``   the probe-light attributes as a renderer needs them
``shader_range``   the exponents a shader takes ``exp()`` of (the float16/float32 range check)
``lights``         the QA's fair baseline: split-sum given the same disc lights
``report``         :class:`ValidationReport` (the ``--json`` output)
``settings``       the QA's cost settings, stated once (no ``pxr``)
``fix``            ``--fix``: fixes in a new layer over the stage
=================  ===========================================================

The checks themselves, as OpenUSD's validator plugin loads them, are
:mod:`usd_shexp.usd.validators` (its module name is the plugin's name).
"""
