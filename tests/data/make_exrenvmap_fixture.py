"""Make ``exrenvmap_cube16.exr``: a real OpenEXR cube map written by OpenEXR's own tool.

Run once (needs OpenEXR's ``exrenvmap``, Debian package ``openexr``); the
output is committed so tests check our cube orientation against OpenEXR
rather than against our own writer.  The source is a 256 x 128 lat-long whose
RGB encodes the direction: ``rgb = 0.5 + 0.5 d`` (OpenEXR lat-long convention).
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

here = Path(__file__).resolve().parent
sys.path.insert(0, str(here.parents[1]))
from usd_shexp.envmap import latlong  # noqa: E402

d = latlong.texel_directions(128, 256).astype(np.float32)
spec = oiio.ImageSpec(256, 128, 3, oiio.FLOAT)
spec.attribute("textureformat", "LatLong Environment")
src = here / "direction_latlong.exr"
out = oiio.ImageOutput.create(str(src))
out.open(str(src), spec)
out.write_image(np.ascontiguousarray(0.5 + 0.5 * d))
out.close()
del out
subprocess.run(["exrenvmap", "-c", "-w", "16", "-o", str(src), str(here / "exrenvmap_cube16.exr")], check=True)
src.unlink()
