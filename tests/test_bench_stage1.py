"""Live2D-Bench Stage 1 metrics on hand-made stacks, against the paper's formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bunraku.bench.stage1 import aggregate_stage1, score_stage1
from bunraku.decompose.stack import LayerStack, StackLayer

W, H = 24, 16


def _layer(name, x, y, w, h, rgb, alpha=255) -> StackLayer:
    t = np.zeros((h, w, 4), np.uint8)
    t[...] = (*rgb, alpha)
    return StackLayer(name, "torso/body", t, (x, y, w, h))


def _stack(layers) -> LayerStack:
    return LayerStack(W, H, list(layers))


# three disjoint opaque rectangles, distinct colours
A = _layer("a", 0, 0, 6, 6, (255, 0, 0))
B = _layer("b", 8, 0, 6, 6, (0, 255, 0))
C = _layer("c", 16, 8, 6, 6, (0, 0, 255))


def test_identity_is_perfect():
    s = score_stage1(_stack([A, B, C]), _stack([A, B, C]))
    assert s.iou_full == pytest.approx(1.0) and s.rgb_l1_full == 0.0
    assert s.psnr == math.inf and s.ssim == pytest.approx(1.0)
    assert s.iou_matched == pytest.approx(1.0) and s.iou_pen == pytest.approx(1.0)
    assert s.cost_pen == pytest.approx(0.0, abs=1e-9) and s.rgb_l1_pen == 0.0
    assert s.order_match == 1.0 and s.order_pen == 1.0 and s.inversions == 0
    assert s.cov_mae == 0.0 and s.dice_loss_pen == pytest.approx(0.0, abs=1e-9)
    assert s.matches == [(0, 0), (1, 1), (2, 2)]


def test_reversed_stack_scores_order_zero():
    s = score_stage1(_stack([C, B, A]), _stack([A, B, C]))
    assert s.matches == [(0, 2), (1, 1), (2, 0)]
    assert s.inversions == 3 and s.order_match == 0.0 and s.order_pen == 0.0
    # matching is by content, so the layer scores stay perfect
    assert s.iou_pen == pytest.approx(1.0) and s.cost_pen == pytest.approx(0.0, abs=1e-9)


def test_missing_layer_is_penalised_as_the_formulas_say():
    s = score_stage1(_stack([A, C]), _stack([A, B, C]))
    assert (s.m, s.n, s.k) == (3, 2, 2)
    assert s.unmatched_rate == pytest.approx(1 / 3)
    assert s.iou_matched == pytest.approx(1.0) and s.iou_pen == pytest.approx(2 / 3)
    assert s.rgb_l1_pen == pytest.approx(1 / 3) and s.cost_pen == pytest.approx(1 / 3)
    assert s.dice_loss_pen == pytest.approx(1 / 3)
    assert s.order_match == 1.0 and s.order_pen == pytest.approx(2 / 3)
    # B's 36 pixels are covered once in the ground truth and never in the prediction
    assert s.cov_mae == pytest.approx(36 / (W * H)) and s.cov_under == s.cov_mae
    assert s.cov_over == 0.0
    assert s.iou_full == pytest.approx(72 / 108)


def test_extra_layer_is_penalised():
    extra = _layer("x", 0, 10, 4, 4, (9, 9, 9))
    s = score_stage1(_stack([A, B, C, extra]), _stack([A, B, C]))
    assert (s.m, s.n, s.k) == (3, 4, 3)
    assert s.iou_pen == pytest.approx(3 / 4) and s.cost_pen == pytest.approx(1 / 4)
    assert s.cov_over == pytest.approx(16 / (W * H)) and s.cov_under == 0.0


def test_pairwise_terms_by_hand():
    gt = _stack([_layer("g", 0, 0, 2, 2, (255, 0, 0))])  # alpha 1 on 4 px
    p = np.zeros((2, 4, 4), np.uint8)
    p[:, :2] = (0, 0, 0, 128)  # alpha 128/255 over the ground truth, black
    p[:, 2:] = (0, 0, 0, 255)  # alpha 1 on 4 more pixels
    pred = _stack([StackLayer("p", "torso/body", p, (0, 0, 4, 2))])
    s = score_stage1(pred, gt)
    h = 128 / 255
    a = 4 * h / (4 + 4 * h + 4 - 4 * h)  # sum min / sum max
    r = 1 / 3  # |(0,0,0) - (1,0,0)| averaged over channels, on the 4 support pixels
    dice = (2 * 4 * h + 1) / (4 + 4 * h * h + 4 + 1)
    assert s.iou_matched == pytest.approx(a)
    assert s.rgb_l1_matched == pytest.approx(r)
    assert s.cost_matched == pytest.approx((r + 1 - a) / 2)
    assert s.dice_loss_matched == pytest.approx(1 - dice)
    assert s.order_match is None and s.order_pen is None  # k < 2: undefined
    # coverage at tau = 0.5: gt 4 px, pred 8 px (128/255 > 0.5)
    assert s.cov_over == pytest.approx(4 / (W * H))


def test_rgb_outside_the_predicted_box_is_black():
    gt = _stack([_layer("g", 0, 0, 4, 4, (255, 255, 255))])
    pred = _stack([_layer("p", 2, 0, 2, 4, (255, 255, 255))])
    s = score_stage1(pred, gt)
    assert s.rgb_l1_matched == pytest.approx(0.5)  # half the support has RGB 0
    assert s.iou_matched == pytest.approx(0.5)


def test_aggregate_is_pair_weighted_and_skips_k_below_2():
    reversed3 = score_stage1(_stack([C, B, A]), _stack([A, B, C]))  # k=3, order 0, weight 3
    ordered2 = score_stage1(_stack([A, B]), _stack([A, B]))  # k=2, order 1, weight 1
    single = score_stage1(_stack([A]), _stack([A]))  # k=1: undefined, excluded
    agg = aggregate_stage1([reversed3, ordered2, single])
    assert agg["order_match"] == pytest.approx(0.25)
    assert agg["order_cases"] == 2 and agg["cases"] == 3
    assert agg["iou_pen"] == pytest.approx(1.0)
    assert aggregate_stage1([single])["order_match"] is None


def test_canvas_mismatch_refused():
    other = LayerStack(W + 1, H, [A])
    with pytest.raises(ValueError, match="canvas sizes differ"):
        score_stage1(other, _stack([A]))
