"""The DFG table an engine needs, as files: ``dfg.exr`` and ``dfg.f32``.

Exactly the table the reconstruction samples (:func:`usd_shexp.model.brdf.dfg_table`),
as Karis's split-sum pair ``(A, B) = (S - B, B)``, rounded to float32:

* ``N x N`` texels (``N = DFG_SIZE``, 64); texel ``(i, j)`` (column i, row j)
  holds the value *at* ``n.v = i / (N - 1)`` and ``sqrt(alpha) = j / (N - 1)``
  (nodes on the texel centres, so the first and last texels sit on 0 and 1);
* lookup: bilinear between nodes, ``x = clamp(n.v, 0, 1) (N - 1)``,
  ``y = sqrt(clamp(alpha, 0, 1)) (N - 1)``; on a GPU with hardware filtering
  that is ``texture(dfg, (vec2(x, y) + 0.5) / N)``;
* ``dfg.f32``: raw little-endian float32, row-major ``[j][i][c]`` with
  ``c = 0`` A and ``c = 1`` B (``N * N * 2 * 4`` bytes, no header): uploaded
  as is it is an RG32F texture whose first row is alpha = 0;
* ``dfg.exr``: the same as a 2-channel float OpenEXR, ``R`` = A, ``G`` = B,
  scan line j = row j (the first scan line is alpha = 0).
"""

from __future__ import annotations

import os

import numpy as np

from usd_shexp.atomic_write import write_bytes
from usd_shexp.envmap import exr_file
from usd_shexp.model.brdf import dfg_table

RAW_NAME = "dfg.f32"
EXR_NAME = "dfg.exr"


def dfg_texels() -> np.ndarray:
    """``(N, N, 2)`` float32 ``[j (sqrt alpha), i (n.v), (A, B)]`` of the process-wide table."""
    table = dfg_table()  # table.s[i, j], table.b[i, j]: i over n.v, j over sqrt(alpha)
    texels = np.stack([table.s - table.b, table.b], axis=-1).transpose(1, 0, 2)
    return np.ascontiguousarray(texels, dtype=np.float32)


def write_dfg(folder: str) -> dict:
    """Write ``dfg.f32`` and ``dfg.exr`` into ``folder``; returns their manifest entry."""
    import OpenImageIO as oiio

    texels = dfg_texels()
    size = texels.shape[0]
    write_bytes(os.path.join(folder, RAW_NAME), texels.astype("<f4").tobytes())
    spec = oiio.ImageSpec(size, size, 2, oiio.FLOAT)
    spec.channelnames = ("R", "G")
    spec.attribute("compression", "zip")
    spec.attribute("DateTime", "")  # no time stamp: same table, same bytes
    path = os.path.join(folder, EXR_NAME)

    def write(name: str) -> None:
        out = oiio.ImageOutput.create(path)
        if out is None or not out.open(name, spec):
            raise OSError(f"{path}: cannot write image: {oiio.geterror()}")
        ok = out.write_image(texels)
        ok = out.close() and ok
        if not ok:
            raise OSError(f"{path}: failed writing image: {oiio.geterror()}")

    # made in memory, written by Python: a full disk raises instead of hanging OpenEXR (envmap.exr_file)
    write_bytes(path, exr_file.in_memory(write, texels.nbytes))
    return {
        "raw": RAW_NAME,
        "exr": EXR_NAME,
        "size": size,
        "channels": ["A", "B"],
        "exrChannels": {"R": "A", "G": "B"},
        "rawLayout": "little-endian float32 [row j][column i][channel A, B]",
        "column": "n.v = i / (size - 1)",
        "row": "sqrt(alpha) = j / (size - 1)",
        "lookup": "bilinear between nodes at x = n.v (size-1), y = sqrt(alpha) (size-1); "
                  "hardware: texture(dfg, (vec2(x, y) + 0.5) / size)",
        "reconstruction": "S = A + B; E = F0 (S PQ + L0) + (1 - F0) (B PQ T + L1), L0 and L1 the probe lights' GGX terms",
    }


__all__ = ["RAW_NAME", "EXR_NAME", "dfg_texels", "write_dfg"]
