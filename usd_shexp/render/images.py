"""A frame's pictures: linear EXR and tone-mapped PNG through OpenImageIO (pxr-free).

Every frame of one render is tone-mapped with ONE exposure (:func:`exposure`:
the 99th percentile of the reference's luminance, else of SHE's, maps to
0.8), then clipped to [0, 1] and encoded with the sRGB transfer function.
The EXR files hold the linear values (float32, ``lin_rec709_scene`` or the
manifest's colour space) and an alpha channel: 1 where the pixel has a
value (covered; for the reference and error frames, sampled), 0 elsewhere.
A sparse frame's PNG (a reference sample of a large frame) fills every
covered pixel within ``r`` pixels of a sample with the nearest sample's
value, ``r = max(FILL_RADIUS, 2 sqrt(covered / samples))`` (twice the mean
spacing of the samples), for viewing only; its EXR is not filled.
"""

from __future__ import annotations

import numpy as np

#: Luminance weights (Rec. 709).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
#: Pixels around a sample that a sparse frame's PNG fills, at least.
FILL_RADIUS = 3


def exposure(*images_and_masks) -> float:
    """The one scale of all PNGs: ``0.8 / p99(luminance)`` of the first ``(image, mask)`` pair with pixels."""
    for image, mask in images_and_masks:
        lum = image[mask] @ LUMINANCE
        if lum.size and np.percentile(lum, 99) > 0:
            return float(0.8 / np.percentile(lum, 99))
    return 1.0


def srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def filled(image: np.ndarray, mask: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """``image`` with covered pixels near a masked pixel set to the nearest one's value (module doc)."""
    from scipy.ndimage import distance_transform_edt

    if mask.all() or not mask.any():
        return image
    distance, (rows, cols) = distance_transform_edt(~mask, return_indices=True)
    out = image[rows, cols]
    keep = covered & (distance <= max(FILL_RADIUS, 2.0 * np.sqrt(covered.sum() / mask.sum())))
    return np.where(keep[..., None], out, 0.0)


def write_exr(path: str, image: np.ndarray, mask: np.ndarray) -> None:
    import OpenImageIO as oiio

    rgba = np.concatenate([image, mask[..., None]], axis=-1).astype(np.float32)
    spec = oiio.ImageSpec(rgba.shape[1], rgba.shape[0], 4, oiio.FLOAT)
    spec.attribute("compression", "zip")
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(), np.ascontiguousarray(rgba))
    if not buf.write(path):
        raise OSError(f"{path}: cannot write: {buf.geterror()}")


def write_png(path: str, image: np.ndarray, scale: float) -> None:
    import OpenImageIO as oiio

    rgb = np.rint(srgb(image * scale) * 255.0).astype(np.uint8)
    spec = oiio.ImageSpec(rgb.shape[1], rgb.shape[0], 3, oiio.UINT8)
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(), np.ascontiguousarray(rgb))
    if not buf.write(path):
        raise OSError(f"{path}: cannot write: {buf.geterror()}")


def write_frames(folder: str, frames: dict, covered: np.ndarray, scale: float) -> list[str]:
    """``frames``: name -> ``(image (H, W, 3), mask (H, W))``; writes ``<name>.exr`` and ``<name>.png`` into
    ``folder``; returns the file names."""
    import os

    names = []
    for name, (image, mask) in frames.items():
        write_exr(os.path.join(folder, f"{name}.exr"), image, mask)
        write_png(os.path.join(folder, f"{name}.png"), filled(image, mask, covered), scale)
        names += [f"{name}.exr", f"{name}.png"]
    return names


__all__ = ["exposure", "filled", "write_exr", "write_png", "write_frames", "FILL_RADIUS"]
