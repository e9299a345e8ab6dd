"""The segmentation network's input frame: a character's alpha box made square and
resized to ``INPUT`` x ``INPUT`` (aspect kept, centred). Shared by inference and by the
trainer, which cuts its samples the same way."""

from __future__ import annotations

import cv2
import numpy as np

from bunraku.rig.taxonomy import SUBCLASS_IDS

BACKGROUND = len(SUBCLASS_IDS)  # label of non-character pixels
N_LABELS = BACKGROUND + 1
INPUT = 256
BOX_JITTER = 0.04  # of the box size, each side


def fit_box(alpha: np.ndarray, rng: np.random.Generator | None = None) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the square region, in the image's pixels, that ``to_input`` maps
    to the network input: the alpha > 0 box made square around its centre (+ jitter)."""
    ys, xs = np.nonzero(alpha > 0)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    side = max(x1 - x0, y1 - y0)
    if rng is not None:
        side = side * (1.0 + rng.uniform(0, 2 * BOX_JITTER))
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    if rng is not None:
        cx += rng.uniform(-BOX_JITTER, BOX_JITTER) * side
        cy += rng.uniform(-BOX_JITTER, BOX_JITTER) * side
    s = int(np.ceil(side)) + 2
    return int(round(cx - s / 2)), int(round(cy - s / 2)), s, s


def to_input(image: np.ndarray, box: tuple[int, int, int, int], size: int = INPUT,
             nearest: bool = False, fill: int | None = None) -> np.ndarray:
    """The square ``box`` of ``image`` resized to size x size; outside the image ``fill``
    (default: ``BACKGROUND`` for a label map, ``nearest``; else 0)."""
    x, y, w, h = box
    pad = [(max(0, -y), max(0, y + h - image.shape[0])), (max(0, -x), max(0, x + w - image.shape[1]))]
    pad += [(0, 0)] * (image.ndim - 2)
    if fill is None:
        fill = BACKGROUND if nearest else 0
    big = np.pad(image, pad, constant_values=fill)
    crop = big[y + pad[0][0]: y + pad[0][0] + h, x + pad[1][0]: x + pad[1][0] + w]
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    if crop.ndim == 3 and crop.shape[2] > 4:  # OpenCV resizes at most 4 channels at once
        return np.concatenate([cv2.resize(np.ascontiguousarray(crop[..., i:i + 4]), (size, size),
                                          interpolation=interp).reshape(size, size, -1)
                               for i in range(0, crop.shape[2], 4)], axis=2)
    return cv2.resize(crop, (size, size), interpolation=interp)
