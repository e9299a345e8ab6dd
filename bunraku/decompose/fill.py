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


def pull_push(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``values`` (H, W, C) float; ``known`` (H, W) bool or weights in [0, 1]. Returns the
    same array with unknown pixels filled from the known ones (known pixels unchanged).
    With no known pixel at all the result is zeros."""
    v = np.asarray(values, np.float64)
    w = np.asarray(known, np.float64)
    if not (w > 0).any():
        return np.zeros_like(v)
    levels = []
    cw, cv = w, v * w[..., None]
    while True:
        levels.append((cw, cv))
        h, wd = cw.shape
        if h == 1 and wd == 1:
            break
        ph, pw = h + (h & 1), wd + (wd & 1)
        cw = np.pad(cw, ((0, ph - h), (0, pw - wd)))
        cv = np.pad(cv, ((0, ph - h), (0, pw - wd), (0, 0)))
        cw = cw.reshape(ph // 2, 2, pw // 2, 2).sum(axis=(1, 3))
        cv = cv.reshape(ph // 2, 2, pw // 2, 2, -1).sum(axis=(1, 3))
    cw, cv = levels[-1]
    filled = cv / np.maximum(cw, 1e-12)[..., None]
    for lw, lv in reversed(levels[:-1]):
        h, wd = lw.shape
        ch, cw_ = filled.shape[:2]
        # cv2's half-pixel centres put each coarse cell's value at its 2x2 block's centre
        up = cv2.resize(filled, (2 * cw_, 2 * ch), interpolation=cv2.INTER_LINEAR)
        up = up.reshape(2 * ch, 2 * cw_, -1)[:h, :wd]
        # Partly known coarse cells blend their own average with the coarser estimate.
        a = np.clip(lw, 0.0, 1.0)[..., None]
        own = lv / np.maximum(lw, 1e-12)[..., None]
        filled = a * own + (1.0 - a) * up
    out = filled
    exact = w >= 1.0
    out[exact] = v[exact]
    return out
