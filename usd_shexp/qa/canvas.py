"""The drawing surface of the preview strips and the report's heat maps: tiles, text that never overlaps.

:class:`Canvas` is an OpenImageIO float buffer in display values; every
label drawn on it is measured (``ImageBufAlgo.text_size``, the font shipped
with OpenImageIO) and its box recorded (:attr:`Canvas.labels`: ``x0, y0,
x1, y1``, pixels, ``y`` down), so a layout can be checked for overlaps.
:class:`Grid` is the strip layout both images share: a label column as wide
as its widest label, then one column per alpha as wide as the larger of the
tile and its widest figure, and rows as tall as the larger of the tile and
their lines of text -- sized from the text itself, so labels cannot run
into each other or into the tiles whatever the tile size.
Imports no ``pxr``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

# Layout, pixels.
MARGIN, GAP, PAD = 10, 6, 10
FONT_SIZE, TITLE_FONT_SIZE = 13, 15
LINE_H = FONT_SIZE + 5
TITLE_H, HEADER_H, BLOCK_GAP = TITLE_FONT_SIZE + 12, LINE_H + 4, 18
CANVAS = (0.12, 0.12, 0.12)
TEXT = (0.92, 0.92, 0.92)
DIM_TEXT = (0.65, 0.65, 0.65)


def text_box(text: str, size: int = FONT_SIZE) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` of ``text`` drawn at the origin with its baseline at 0 (OpenImageIO's measure;
    an estimate of 0.62 ``size`` per character where no font is available)."""
    import OpenImageIO as oiio

    roi = oiio.ImageBufAlgo.text_size(text, int(size))
    if roi.defined and roi.width > 0:
        return roi.xbegin, roi.ybegin, roi.xend, roi.yend
    return 0, -int(size * 0.75), int(np.ceil(0.62 * size * len(text))), int(size * 0.25)


def text_width(text: str, size: int = FONT_SIZE) -> int:
    x0, _, x1, _ = text_box(text, size)
    return x1 - min(x0, 0)


class Canvas:
    """An OpenImageIO float buffer in display values, with text drawing and the drawn labels' boxes."""

    def __init__(self, width: int, height: int):
        import OpenImageIO as oiio

        self._oiio = oiio
        self.width, self.height = int(width), int(height)
        self.buf = oiio.ImageBuf(oiio.ImageSpec(self.width, self.height, 3, oiio.FLOAT))
        oiio.ImageBufAlgo.fill(self.buf, CANVAS)
        self.text_ok = True
        self.labels: list[dict] = []

    def paste(self, x: int, y: int, display: np.ndarray) -> None:
        h, w = display.shape[:2]
        roi = self._oiio.ROI(int(x), int(x) + w, int(y), int(y) + h, 0, 1, 0, 3)
        self.buf.set_pixels(roi, np.ascontiguousarray(display, dtype=np.float32))

    def text(self, x: int, y: int, text: str, size: int = FONT_SIZE, color=TEXT, align: str = "left") -> None:
        """Draw ``text`` with its baseline at ``y`` (``align``: left, center, right of ``x``); its box is recorded.
        A failure to draw is recorded (:attr:`text_ok`) with one warning instead of raised."""
        x0, y0, x1, y1 = text_box(text, size)
        shift = {"left": 0, "center": -(x1 - x0) // 2, "right": -(x1 - x0)}[align]
        self.labels.append({"text": text, "box": [int(x) + shift + x0, int(y) + y0, int(x) + shift + x1, int(y) + y1]})
        if not self.text_ok:
            return
        ok = self._oiio.ImageBufAlgo.render_text(self.buf, int(x) + shift, int(y), text, int(size), "", color)
        if not ok:
            self.text_ok = False
            warnings.warn(f"OpenImageIO could not draw text ({self.buf.geterror()}); the PNG has no labels, "
                          "see its JSON legend", stacklevel=3)

    def pixels(self) -> np.ndarray:
        return self.buf.get_pixels(self._oiio.FLOAT)


@dataclass(frozen=True)
class Grid:
    """A strip's columns: ``label_w`` (the label column), ``col_w`` (one alpha column, >= the tile),
    ``tile`` (tile size); ``col_x(i)``: the left edge of column ``i``'s tile (tiles centred in columns)."""

    tile: int
    columns: int
    label_w: int
    col_w: int

    @classmethod
    def fit(cls, tile: int, columns: int, labels, figures, min_label: int = 0) -> "Grid":
        """The narrowest grid whose label column holds every ``labels`` text and whose columns hold every
        ``figures`` text (a column heading, a number under a tile), each with :data:`PAD` to spare."""
        label_w = max([min_label] + [text_width(t) for t in labels]) + PAD
        col_w = max([int(tile)] + [text_width(t) + PAD for t in figures])
        return cls(int(tile), int(columns), label_w, col_w)

    def col_x(self, i: int) -> int:
        return MARGIN + self.label_w + i * (self.col_w + GAP) + (self.col_w - self.tile) // 2

    def centre(self, i: int) -> int:
        return self.col_x(i) + self.tile // 2

    @property
    def width(self) -> int:
        return 2 * MARGIN + self.label_w + self.columns * (self.col_w + GAP) - GAP

    def row_height(self, lines: int) -> int:
        """A tile row that also holds ``lines`` lines of label text."""
        return max(self.tile, lines * LINE_H)


def overlaps(boxes: list) -> list[tuple[int, int]]:
    """Index pairs of the ``(x0, y0, x1, y1)`` boxes that intersect (touching edges do not)."""
    b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
    out = []
    for i in range(len(b)):
        hit = (b[i, 0] < b[i + 1:, 2]) & (b[i + 1:, 0] < b[i, 2]) & (b[i, 1] < b[i + 1:, 3]) & (b[i + 1:, 1] < b[i, 3])
        out += [(i, i + 1 + int(j)) for j in np.nonzero(hit)[0]]
    return out


__all__ = ["Canvas", "Grid", "text_box", "text_width", "overlaps", "MARGIN", "GAP", "FONT_SIZE", "TITLE_FONT_SIZE",
           "LINE_H", "TITLE_H", "HEADER_H", "BLOCK_GAP", "CANVAS", "TEXT", "DIM_TEXT"]
