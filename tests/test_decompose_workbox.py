"""The learned decomposer's shortcuts for large canvases change no pixel: the work on the
character's box (a transparent margin moves the layers and nothing else), the windowed
argmax of the upsampled logits, and the pull-push fill against its plain form."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from bunraku.decompose.fill import pull_push
from bunraku.decompose.learned.completion import CompletionNet
from bunraku.decompose.learned.infer import COMPLETION_NAME, LearnedDecomposer, shipped_weights, upsampled_argmax
from bunraku.decompose.learned.weights import load_weights
from bunraku.rig.taxonomy import SUBCLASS_IDS

S = 72
SKIN, IRIS, TAIL, BANGS = (SUBCLASS_IDS.index(s) for s in ("face/skin", "eyes/iris_r", "hair/tail", "hair/front"))


class Fixed(LearnedDecomposer):
    """The decomposer with its network replaced by a label map (placed at ``offset``)."""

    def __init__(self, labels: np.ndarray, completion_net=None, offset=(0, 0), complete=True):
        order = {s: 0.5 for s in SUBCLASS_IDS} | {"face/skin": 0.4, "eyes/iris_r": 0.6, "hair/tail": 0.1,
                                                  "hair/front": 0.8}
        super().__init__(None, {"labels": list(SUBCLASS_IDS), "input": 64, "draw_order": order}, complete,
                         completion_net)
        self.fixed, self.offset = labels, offset

    def segment(self, colour, alpha):
        out = np.full(alpha.shape, -1)
        y, x = self.offset
        out[y:y + self.fixed.shape[0], x:x + self.fixed.shape[1]] = self.fixed
        out[alpha <= 0] = -1
        return out


def _scene():
    yy, xx = np.mgrid[:S, :S]
    face = np.hypot(xx - 36, yy - 38) <= 22
    eye = np.hypot(xx - 28, yy - 36) <= 5
    bangs = face & (yy < 26)
    tail = (np.hypot(xx - 66, yy - 60) <= 5) & ~face
    image = np.zeros((S, S, 4), np.uint8)
    image[face] = (240, 200, 180, 255)
    image[eye] = (30, 60, 200, 255)
    image[bangs] = (80, 40, 20, 255)
    image[tail] = (90, 50, 20, 255)
    soft = (cv2.GaussianBlur(face.astype(np.float64), (0, 0), 0.8) * 255).astype(np.uint8)
    image[..., 3] = np.maximum(image[..., 3] * (face | tail), np.where(face, 0, soft) * ~tail)
    labels = np.full((S, S), -1)
    labels[face], labels[eye], labels[bangs], labels[tail] = SKIN, IRIS, BANGS, TAIL
    return image, labels


@pytest.mark.parametrize("learned", [False, True])
def test_a_transparent_margin_moves_the_layers_and_nothing_else(learned):
    net = load_weights(shipped_weights(COMPLETION_NAME), CompletionNet)[0] if learned else None
    if learned and net is None:
        pytest.skip("no completion weights shipped")
    image, labels = _scene()
    base = Fixed(labels, net).decompose(image)
    for dy, dx in ((40, 106), (2, 0), (0, 64)):  # even offsets: the boxes round alike
        big = np.zeros((S + dy + 30, S + dx + 50, 4), np.uint8)
        big[dy:dy + S, dx:dx + S] = image
        moved = Fixed(labels, net, (dy, dx)).decompose(big)
        assert [l.name for l in moved.layers] == [l.name for l in base.layers]
        for a, b in zip(base.layers, moved.layers):
            assert b.box == (a.box[0] + dx, a.box[1] + dy, a.box[2], a.box[3])
            np.testing.assert_array_equal(a.texture, b.texture)
    d = Fixed(labels, net)
    d.decompose(image)
    assert set(d.timings) == {"gate", "segmentation", "split", "completion"}


@pytest.mark.parametrize("size, rows, cols", [(300, (0, 300), (0, 300)), (517, (40, 500), (3, 260)),
                                              (64, (10, 20), (0, 64)), (1000, (999, 1000), (0, 7))])
def test_windowed_argmax_is_the_argmax_of_the_upsampled_logits(size, rows, cols):
    torch.manual_seed(size)
    logits = torch.randn(1, 12, 32, 32) * 4
    want = F.interpolate(logits, size=(size, size), mode="bilinear", align_corners=False)[0].argmax(0).numpy()
    where = np.ones((rows[1] - rows[0], cols[1] - cols[0]), bool)
    got = upsampled_argmax(logits[0].numpy(), size, rows, cols, where)
    np.testing.assert_array_equal(got, want[rows[0]:rows[1], cols[0]:cols[1]])


def _pull_push_plain(values, known):
    """The fill as first written (padding, reshaped sums, blending every pixel)."""
    v, w = np.asarray(values, np.float64), np.asarray(known, np.float64)
    levels, cw, cv = [], w, v * w[..., None]
    while True:
        levels.append((cw, cv))
        h, wd = cw.shape
        if h == 1 and wd == 1:
            break
        ph, pw = h + (h & 1), wd + (wd & 1)
        cw = np.pad(cw, ((0, ph - h), (0, pw - wd))).reshape(ph // 2, 2, pw // 2, 2).sum(axis=(1, 3))
        cv = np.pad(cv, ((0, ph - h), (0, pw - wd), (0, 0))).reshape(ph // 2, 2, pw // 2, 2, -1).sum(axis=(1, 3))
    filled = levels[-1][1] / np.maximum(levels[-1][0], 1e-12)[..., None]
    for lw, lv in reversed(levels[:-1]):
        h, wd = lw.shape
        ch, cw_ = filled.shape[:2]
        up = cv2.resize(filled, (2 * cw_, 2 * ch), interpolation=cv2.INTER_LINEAR).reshape(2 * ch, 2 * cw_, -1)[:h, :wd]
        a = np.clip(lw, 0.0, 1.0)[..., None]
        filled = a * (lv / np.maximum(lw, 1e-12)[..., None]) + (1.0 - a) * up
    filled[w >= 1.0] = v[w >= 1.0]
    return filled


def test_pull_push_is_the_plain_fill_bit_for_bit_on_pixel_values():
    rng = np.random.default_rng(0)
    for h, w, c in ((1, 1, 3), (1, 9, 3), (7, 13, 1), (33, 64, 3), (64, 33, 2), (101, 77, 3)):
        values = rng.integers(0, 256, (h, w, c)).astype(np.float64)
        known = rng.uniform(size=(h, w)) > rng.uniform(0.05, 0.95)
        known.flat[0] = True
        np.testing.assert_array_equal(pull_push(values, known), _pull_push_plain(values, known))
        weights = np.where(known, rng.uniform(size=(h, w)), 0.0)  # soft weights: to rounding
        np.testing.assert_allclose(pull_push(values, weights), _pull_push_plain(values, weights), rtol=0, atol=1e-9)
