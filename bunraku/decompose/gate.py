"""The character/background gate: which pixels of a flat image are the character.

- An image with transparency: the character is its alpha; there is no background layer.
- An opaque image whose border is (mostly) one colour B: the background is the part of
  the image connected to the border whose colour lies within ``BG_DISTANCE`` of B; the
  rim of the character next to it gets a soft alpha from the colour distance (an
  anti-aliased edge is a mix alpha F + (1 - alpha) B), and its colour is unmixed from B.
  The background becomes one static, opaque, canvas-sized layer, completed under the
  character by ``fill.pull_push``.
- Any other opaque image: no background can be told apart classically; everything is
  the character and a note says so (a learned decomposer may still find one).

``background_mask`` lets a learned decomposer supply its own non-character pixels (the
paper's limitation: a sheet of paper behind a chibi must not animate as a body part).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from bunraku.decompose.fill import pull_push

# RGB Euclidean distances on the 0-255 scale, chosen on the example's flattened image
# over white, slate blue and beige, lossless and JPEG q95/q85
# (``benchmarks/bench_stage1.py --gate``): gate-vs-true soft alpha IoU 0.988-0.991 at
# 16 / 96; at 24 over white the shirt's near-white pixels leak into the background
# (0.967); the edge distance moves the IoU by < 0.005 between 48 and 255.
BG_DISTANCE = 16.0
EDGE_DISTANCE = 96.0
UNIFORM_BORDER = 0.6  # share of border pixels within BG_DISTANCE of B for "one colour"
EDGE_PX = 2


@dataclass
class GateResult:
    """``alpha``: (H, W) float in [0, 1], the character; ``colour``: (H, W, 3) uint8, the
    character's straight colour; ``background``: (H, W, 4) uint8 static layer or None."""

    alpha: np.ndarray
    colour: np.ndarray
    background: np.ndarray | None
    notes: list[str] = field(default_factory=list)


def gate(image: np.ndarray, background_mask: np.ndarray | None = None) -> GateResult:
    """Split ``image`` ((H, W, 4) uint8 straight alpha, canvas pixels)."""
    rgb = image[..., :3]
    alpha = image[..., 3].astype(np.float64) / 255.0
    if (image[..., 3] < 255).any():
        return GateResult(alpha, rgb.copy(), None)
    if background_mask is not None:
        return _split(rgb, background_mask.astype(bool), None)
    border = np.concatenate([rgb[0], rgb[-1], rgb[:, 0], rgb[:, -1]]).astype(np.float64)
    b = np.median(border, axis=0)
    if (np.linalg.norm(border - b, axis=1) <= BG_DISTANCE).mean() < UNIFORM_BORDER:
        return GateResult(alpha, rgb.copy(), None, [
            "the background is not one colour: it is kept as part of the character"])
    dist = np.linalg.norm(rgb.astype(np.float64) - b, axis=2)
    near = (dist <= BG_DISTANCE).astype(np.uint8)
    _, labels = cv2.connectedComponents(near, connectivity=4)
    edge_labels = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    bg = np.isin(labels, edge_labels[edge_labels > 0]) & (near > 0)
    if bg.all():
        return GateResult(np.zeros_like(alpha), rgb.copy(), None,
                          ["the image is a single colour: no character found"])
    return _split(rgb, bg, (b, dist))


def _split(rgb: np.ndarray, bg: np.ndarray, colour_model) -> GateResult:
    alpha = (~bg).astype(np.float64)
    colour = rgb.astype(np.float64)
    if colour_model is not None:
        b, dist = colour_model
        ring = cv2.dilate(bg.astype(np.uint8), np.ones((2 * EDGE_PX + 1,) * 2, np.uint8)) > 0
        rim = ring & ~bg
        a = np.clip(dist[rim] / EDGE_DISTANCE, 1.0 / 255.0, 1.0)
        alpha[rim] = a
        colour[rim] = np.clip(b + (colour[rim] - b) / a[:, None], 0, 255)
    background = np.empty(rgb.shape[:2] + (4,), np.uint8)
    background[..., :3] = np.round(pull_push(rgb.astype(np.float64), bg)).clip(0, 255)
    background[..., 3] = 255
    return GateResult(alpha, np.round(colour).astype(np.uint8), background)
