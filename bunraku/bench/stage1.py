"""Live2D-Bench Stage 1 metrics, exactly as the paper's App. "Benchmark" defines them.

A predicted ordered RGBA stack P (n layers) is scored against a ground-truth stack G
(m layers) on the same canvas. RGB and alpha are in [0, 1]; eps = 1e-8. A layer's RGB
outside its texture box is 0 (transparent black), as it is in its canvas-sized PNG.

- Full image: soft alpha IoU of the max-pooled alphas (Eq. bench_ioufull); RGB-L1 of the
  composites on the ground-truth support alpha_full^g > 0 (Eq. bench_rgbl1); PSNR
  (255-range MSE) and SSIM (scikit-image defaults: 7x7 uniform window, channel mean) of
  the composites. Composites are "over" a ``background`` colour (the paper does not
  say which; white by default, as its matched-layer LPIPS uses) quantised to 8 bits.
  LPIPS is not computed: no offline AlexNet trunk (docs/stack.md).
- Hungarian matching (scipy ``linear_sum_assignment``, rectangular) on
  c_ij = (r_ij + (1 - a_ij)) / 2 with pairwise soft IoU a_ij and RGB-L1 r_ij on the
  ground-truth layer's support; matched means over the k = min(m, n) pairs, penalised
  sums with u = max(m, n) - k phantom layers (a = 0, r = 1, c = 1) over max(m, n).
- Order: inversions I of the predicted indices read in ground-truth order;
  O_match = 1 - I / C(k, 2), undefined (None) for k < 2; O_pen = O_match k / max(m, n).
- Cov-MAE at tau = 0.5 with its over / under split; squared soft Dice (s = 1) loss on
  the matched pairs, matched and penalised (unmatched loss 1, over max(m, n)).

Pairwise terms are summed over box intersections only, so memory is one canvas, not
m x n of them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from bunraku.decompose.stack import LayerStack
from bunraku.render.compare import psnr, ssim

EPS = 1e-8
TAU = 0.5
DICE_SMOOTH = 1.0


@dataclass
class Stage1Scores:
    """One case. ``order_match`` / ``order_pen`` are None when k < 2. ``psnr`` is inf
    for identical composites. ``matches``: (ground-truth index, predicted index) pairs
    in ground-truth order."""

    m: int
    n: int
    k: int
    iou_full: float
    rgb_l1_full: float
    psnr: float
    ssim: float
    iou_matched: float
    iou_pen: float
    rgb_l1_matched: float
    rgb_l1_pen: float
    cost_matched: float
    cost_pen: float
    order_match: float | None
    order_pen: float | None
    inversions: int
    unmatched_rate: float
    cov_mae: float
    cov_over: float
    cov_under: float
    dice_loss_matched: float
    dice_loss_pen: float
    matches: list[tuple[int, int]]

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class _Plane:
    """One layer as float planes over its box clipped to the canvas."""

    x0: int
    y0: int
    alpha: np.ndarray  # (h, w) in [0, 1]
    rgb: np.ndarray  # (h, w, 3) in [0, 1]

    @property
    def x1(self) -> int:
        return self.x0 + self.alpha.shape[1]

    @property
    def y1(self) -> int:
        return self.y0 + self.alpha.shape[0]


def _planes(stack: LayerStack) -> list[_Plane]:
    out = []
    for layer in stack.layers:
        x, y, w, h = layer.box
        cx0, cy0 = max(x, 0), max(y, 0)
        cx1, cy1 = min(x + w, stack.width), min(y + h, stack.height)
        cx1, cy1 = max(cx1, cx0), max(cy1, cy0)
        t = layer.texture[cy0 - y:cy1 - y, cx0 - x:cx1 - x].astype(np.float64) / 255.0
        out.append(_Plane(cx0, cy0, t[..., 3], t[..., :3]))
    return out


def composite(stack: LayerStack, background=(1.0, 1.0, 1.0)) -> np.ndarray:
    """The stack drawn back to front with "over" onto ``background`` (RGB in [0, 1]):
    (H, W, 3) uint8."""
    out = np.empty((stack.height, stack.width, 3), np.float64)
    out[:] = np.asarray(background, np.float64)
    for p in _planes(stack):
        a = p.alpha[..., None]
        region = out[p.y0:p.y1, p.x0:p.x1]
        region[:] = p.rgb * a + region * (1.0 - a)
    return np.round(out * 255.0).astype(np.uint8)


def _full_alpha(planes: list[_Plane], h: int, w: int) -> np.ndarray:
    full = np.zeros((h, w), np.float64)
    for p in planes:
        np.maximum(full[p.y0:p.y1, p.x0:p.x1], p.alpha, out=full[p.y0:p.y1, p.x0:p.x1])
    return full


def _coverage(planes: list[_Plane], h: int, w: int) -> np.ndarray:
    cov = np.zeros((h, w), np.int32)
    for p in planes:
        cov[p.y0:p.y1, p.x0:p.x1] += p.alpha > TAU
    return cov


def pairwise(gt: list[_Plane], pred: list[_Plane]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, r, dice) as (m, n) arrays: soft alpha IoU (Eq. bench_aij), RGB-L1 on the
    ground-truth layer's support (Eq. bench_rij) and squared soft Dice (Eq. bench_dice)."""
    m, n = len(gt), len(pred)
    a = np.zeros((m, n))
    r = np.zeros((m, n))
    dice = np.zeros((m, n))
    sum_g = [g.alpha.sum() for g in gt]
    sum_p = [p.alpha.sum() for p in pred]
    sq_g = [(g.alpha ** 2).sum() for g in gt]
    sq_p = [(p.alpha ** 2).sum() for p in pred]
    for i, g in enumerate(gt):
        support = g.alpha > 0
        count = support.sum()
        # Where the predicted layer has no texture its RGB is 0: |0 - R_g| = R_g.
        base = g.rgb.mean(axis=2)[support].sum()
        for j, p in enumerate(pred):
            x0, y0 = max(g.x0, p.x0), max(g.y0, p.y0)
            x1, y1 = min(g.x1, p.x1), min(g.y1, p.y1)
            inter = prod = err = 0.0
            if x1 > x0 and y1 > y0:
                ga = g.alpha[y0 - g.y0:y1 - g.y0, x0 - g.x0:x1 - g.x0]
                pa = p.alpha[y0 - p.y0:y1 - p.y0, x0 - p.x0:x1 - p.x0]
                gr = g.rgb[y0 - g.y0:y1 - g.y0, x0 - g.x0:x1 - g.x0]
                pr = p.rgb[y0 - p.y0:y1 - p.y0, x0 - p.x0:x1 - p.x0]
                inter = np.minimum(ga, pa).sum()
                prod = (ga * pa).sum()
                s = ga > 0
                err = (np.abs(pr - gr).mean(axis=2)[s] - gr.mean(axis=2)[s]).sum()
            a[i, j] = inter / (sum_g[i] + sum_p[j] - inter + EPS)
            r[i, j] = (base + err) / (count + EPS)
            dice[i, j] = (2.0 * prod + DICE_SMOOTH) / (sq_g[i] + sq_p[j] + DICE_SMOOTH)
    return a, r, dice


def inversions(seq: list[int]) -> int:
    """#{(s, t): s < t, seq[s] > seq[t]}."""
    return sum(1 for s in range(len(seq)) for t in range(s + 1, len(seq)) if seq[s] > seq[t])


def score_stage1(pred: LayerStack, gt: LayerStack, background=(1.0, 1.0, 1.0)) -> Stage1Scores:
    """Score ``pred`` against ``gt`` (both back to front, same canvas)."""
    if (pred.width, pred.height) != (gt.width, gt.height):
        raise ValueError(f"canvas sizes differ: predicted {pred.width}x{pred.height}, "
                         f"ground truth {gt.width}x{gt.height}")
    if not gt.layers or not pred.layers:
        raise ValueError("both stacks need at least one layer")
    h, w = gt.height, gt.width
    gp, pp = _planes(gt), _planes(pred)
    m, n = len(gp), len(pp)
    k, big = min(m, n), max(m, n)
    u = big - k

    fg, fp = _full_alpha(gp, h, w), _full_alpha(pp, h, w)
    iou_full = np.minimum(fg, fp).sum() / (np.maximum(fg, fp).sum() + EPS)
    ig, ip = composite(gt, background), composite(pred, background)
    support = fg > 0
    diff = np.abs(ip.astype(np.float64) - ig.astype(np.float64)).mean(axis=2) / 255.0
    rgb_l1_full = diff[support].sum() / (support.sum() + EPS)
    psnr_full = psnr(ip, ig, 255.0)
    ssim_full = ssim(ig, ip)

    a, r, dice = pairwise(gp, pp)
    c = (r + (1.0 - a)) / 2.0
    rows, cols = linear_sum_assignment(c)
    pairs = sorted(zip(rows.tolist(), cols.tolist()))
    ma = np.array([a[i, j] for i, j in pairs])
    mr = np.array([r[i, j] for i, j in pairs])
    mc = np.array([c[i, j] for i, j in pairs])
    md = np.array([1.0 - dice[i, j] for i, j in pairs])
    inv = inversions([j for _, j in pairs])
    order = 1.0 - inv / math.comb(k, 2) if k >= 2 else None

    cg, cp = _coverage(gp, h, w), _coverage(pp, h, w)
    over = np.maximum(cp - cg, 0).sum() / (h * w)
    under = np.maximum(cg - cp, 0).sum() / (h * w)

    return Stage1Scores(
        m=m, n=n, k=k,
        iou_full=float(iou_full), rgb_l1_full=float(rgb_l1_full), psnr=psnr_full, ssim=ssim_full,
        iou_matched=float(ma.mean()), iou_pen=float(ma.sum() / big),
        rgb_l1_matched=float(mr.mean()), rgb_l1_pen=float((mr.sum() + u) / big),
        cost_matched=float(mc.mean()), cost_pen=float((mc.sum() + u) / big),
        order_match=order, order_pen=None if order is None else order * k / big,
        inversions=inv, unmatched_rate=u / big,
        cov_mae=float(np.abs(cg - cp).sum() / (h * w)), cov_over=float(over),
        cov_under=float(under),
        dice_loss_matched=float(md.mean()), dice_loss_pen=float((md.sum() + u) / big),
        matches=pairs,
    )


_MEAN_FIELDS = ("iou_full", "rgb_l1_full", "psnr", "ssim", "iou_matched", "iou_pen",
                "rgb_l1_matched", "rgb_l1_pen", "cost_matched", "cost_pen", "unmatched_rate",
                "cov_mae", "cov_over", "cov_under", "dice_loss_matched", "dice_loss_pen")


def aggregate_stage1(cases: list[Stage1Scores]) -> dict[str, float | int | None]:
    """Means over cases; the order scores pair-weighted (weight C(k, 2)) over the cases
    with k >= 2 (None if there are none). PSNR is the mean over finite values."""
    if not cases:
        raise ValueError("no cases to aggregate")
    out: dict[str, float | int | None] = {"cases": len(cases)}
    for f in _MEAN_FIELDS:
        vals = [getattr(s, f) for s in cases]
        if f == "psnr":
            vals = [v for v in vals if math.isfinite(v)] or [math.inf]
        out[f] = float(np.mean(vals))
    ordered = [s for s in cases if s.order_match is not None]
    weights = np.array([math.comb(s.k, 2) for s in ordered], np.float64)
    for f in ("order_match", "order_pen"):
        out[f] = (float((weights * [getattr(s, f) for s in ordered]).sum() / weights.sum())
                  if ordered else None)
    out["order_cases"] = len(ordered)
    return out
