"""Engine export: the probe buffer, the DFG table files and the reference shader.

The pxr-free half of ``usd-shexp export`` (docs/engine.md):
:mod:`.probe_buffer` (the binary layout), :mod:`.light_table` (version 3's shared lights: the stage's
probe lights clustered into one table of sources), :mod:`.dfg_files` (the DFG table),
:mod:`.influence` (default influence radii), :mod:`.staged_folder` (atomic
output), :mod:`.shader_source` (the decoder ``shexp.glsl`` specialised to a buffer),
:mod:`.volume_texture` (a volume's coefficients and light powers as a 3D texture the sampler blends).  Reading probes off a stage is :mod:`usd_shexp.usd.export_stage`.
The generic shader is ``usd_shexp/shaders/shexp.glsl`` (:data:`SHADER_PATH`).
"""

from pathlib import Path

#: The reference GLSL decoder shipped with the package.
SHADER_PATH = Path(__file__).resolve().parent.parent / "shaders" / "shexp.glsl"
