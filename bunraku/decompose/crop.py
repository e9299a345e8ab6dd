"""Cropping a canvas-placed RGBA image to its alpha box."""

from __future__ import annotations

import numpy as np

# Transparent pixels kept around the content so that bilinear sampling and mipmaps at
# the texture edge blend into transparency instead of clamping an opaque edge pixel.
MARGIN_PX = 2


def crop_to_alpha(rgba: np.ndarray, x0: int = 0, y0: int = 0,
                  margin: int = MARGIN_PX) -> tuple[np.ndarray, tuple[int, int, int, int]] | None:
    """Crop ``rgba`` ((h, w, 4) uint8 straight alpha whose top-left pixel sits at canvas
    pixel (x0, y0)) to the box of its alpha > 0 pixels plus ``margin`` transparent pixels
    on every side. Returns (texture, box (x, y, w, h) canvas pixels), or None when the
    image is fully transparent. The margin may reach outside the canvas (box x or y < 0)."""
    if rgba.ndim != 3 or rgba.shape[2] != 4 or rgba.dtype != np.uint8:
        raise ValueError(f"expected (h, w, 4) uint8, got {rgba.shape} {rgba.dtype}")
    alpha = rgba[..., 3] > 0
    rows, cols = np.flatnonzero(alpha.any(axis=1)), np.flatnonzero(alpha.any(axis=0))
    if rows.size == 0:
        return None
    top, bottom, left, right = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    h, w = bottom - top + 2 * margin, right - left + 2 * margin
    out = np.zeros((h, w, 4), np.uint8)
    out[margin:margin + bottom - top, margin:margin + right - left] = rgba[top:bottom, left:right]
    # Fully transparent pixels carry no colour: zero them so files are deterministic.
    out[out[..., 3] == 0] = 0
    return out, (int(x0 + left - margin), int(y0 + top - margin), int(w), int(h))


def place_on_canvas(texture: np.ndarray, box: tuple[int, int, int, int],
                    width: int, height: int) -> np.ndarray:
    """The inverse of ``crop_to_alpha``: ``texture`` drawn into a transparent
    (height, width, 4) canvas at ``box`` (parts outside the canvas are dropped)."""
    out = np.zeros((height, width, 4), np.uint8)
    x, y, w, h = box
    cx0, cy0, cx1, cy1 = max(x, 0), max(y, 0), min(x + w, width), min(y + h, height)
    if cx1 > cx0 and cy1 > cy0:
        out[cy0:cy1, cx0:cx1] = texture[cy0 - y:cy1 - y, cx0 - x:cx1 - x]
    return out
