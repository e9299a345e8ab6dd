"""Classical completion of hidden or unknown pixels: pull-push (a smooth membrane fill).

Known pixels are averaged down an image pyramid (pull) and every unknown pixel takes the
coarser level's estimate, bilinearly upsampled and blended back up (push). O(pixels), no
iteration to converge, smooth across large holes where cv2.inpaint (Telea) is slow and
streaky. Bilinear rather than nearest upsampling: with nearest, a hole showed the coarse
cells as flat squares (and the colour error on the real rigs' hidden pixels was 0.0789
against 0.0767, ``benchmarks/bench_completion.py``)."""

from __future__ import annotations

import cv2
import numpy as np


def _half_sum(a: np.ndarray) -> np.ndarray:
    """Sums of ``a``'s 2x2 blocks, an odd size zero-padded by one."""
    h, w = a.shape[:2]
    if h & 1 or w & 1:
        a = np.pad(a, ((0, h & 1), (0, w & 1)) + ((0, 0),) * (a.ndim - 2))
    return (a[0::2, 0::2] + a[1::2, 0::2]) + (a[0::2, 1::2] + a[1::2, 1::2])


def pull_push(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``values`` (H, W, C) float; ``known`` (H, W) bool or weights in [0, 1]. Returns the
    same array with unknown pixels filled from the known ones (known pixels unchanged).
    With no known pixel at all the result is zeros."""
    v = np.asarray(values, np.float64)
    w = np.asarray(known, np.float64)
    if not (w > 0).any():
        return np.zeros_like(v)
    levels = [(w, v * w[..., None])]
    while levels[-1][0].shape != (1, 1):
        cw, cv = levels[-1]
        levels.append((_half_sum(cw), _half_sum(cv)))
    cw, cv = levels[-1]
    filled = cv / np.maximum(cw, 1e-12)[..., None]
    for i in range(len(levels) - 2, -1, -1):
        lw, lv = levels[i]
        h, wd = lw.shape
        ch, cw_ = filled.shape[:2]
        # cv2's half-pixel centres put each coarse cell's value at its 2x2 block's centre
        up = cv2.resize(filled, (2 * cw_, 2 * ch), interpolation=cv2.INTER_LINEAR)
        up = up.reshape(2 * ch, 2 * cw_, -1)[:h, :wd]
        # Partly known cells blend their own average with the coarser estimate; a cell
        # with weight >= 1 is its own average, one with none the estimate.
        if ((lw > 0) & (lw < 1)).any():
            a = np.clip(lw, 0.0, 1.0)[..., None]
            filled = a * (lv / np.maximum(lw, 1e-12)[..., None]) + (1.0 - a) * up
        elif i:
            filled = np.where(lw[..., None] > 0, lv / np.maximum(lw, 1e-12)[..., None], up)
        else:  # the known pixels are their values (below)
            filled = np.ascontiguousarray(up)
    np.copyto(filled, v, where=(w >= 1.0)[..., None])
    return filled


def fill_hidden(colour: np.ndarray, known: np.ndarray, region: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: ``colour`` ((H, W, 3) uint8) where ``known``, its ``pull_push``
    fill (from the known pixels inside ``region``'s bounding box) on ``region & ~known``,
    0 elsewhere: a layer's visible colour continued under what hides it."""
    out = colour * known[..., None]
    hidden = region & ~known
    if hidden.any():
        rows, cols = np.flatnonzero(region.any(axis=1)), np.flatnonzero(region.any(axis=0))
        y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        filled = pull_push(colour[y0:y1, x0:x1].astype(np.float64), known[y0:y1, x0:x1])
        np.clip(np.round(filled, out=filled), 0, 255, out=filled)
        np.copyto(out[y0:y1, x0:x1], filled, where=hidden[y0:y1, x0:x1, None], casting="unsafe")
    return out
