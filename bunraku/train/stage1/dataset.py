"""Fixed-size training samples for the segmentation network.

A sample is the character's alpha box cut from a render (with ``BOX_JITTER`` random
slack), scaled to fit ``INPUT`` x ``INPUT`` and centred (aspect kept), as
(INPUT, INPUT, 4) uint8 RGBA (A = the character's alpha) and (INPUT, INPUT) uint8
labels (``corpus.BACKGROUND`` off the character)."""

from __future__ import annotations

import cv2
import numpy as np

from bunraku.decompose.learned.corpus import BACKGROUND, CorpusRig, PairRenderer, random_pose

INPUT = 256
RENDER = 512  # longest side of the renders the samples are cut from (px)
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


def build_samples(rigs: list[CorpusRig], poses: int, seed: int, progress=None
                  ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``poses`` random poses (the first at rest) per rig -> (X (N, S, S, 4) uint8,
    Y (N, S, S) uint8, character group per sample)."""
    xs, ys, groups = [], [], []
    for k, cr in enumerate(rigs):
        rng = np.random.default_rng([seed, k])
        r = PairRenderer(cr.rig, RENDER)
        try:
            for p in range(poses):
                values = cr.rig.rest_values() if p == 0 else random_pose(cr.rig, rng)
                image, labels = r(values)
                if not (image[..., 3] > 0).any():
                    continue
                box = fit_box(image[..., 3], rng)
                xs.append(to_input(image, box))
                y = to_input(labels, box, nearest=True)
                y[xs[-1][..., 3] == 0] = BACKGROUND
                ys.append(y)
                groups.append(cr.group)
        finally:
            r.release()
        if progress is not None:
            progress(cr.name)
    return np.stack(xs), np.stack(ys), groups
