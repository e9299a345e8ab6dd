"""The character/background gate: which pixels of a flat image are the character.

- An image with transparency: the character is its alpha; there is no background layer.
- An opaque image whose border is (mostly) one colour B: the background is the part of
  the image connected to the border whose colour lies within ``BG_DISTANCE`` of B; the
  rim of the character next to it gets a soft alpha from the colour distance (an
  anti-aliased edge is a mix alpha F + (1 - alpha) B), and its colour is unmixed from B.
  The background becomes one static, opaque, canvas-sized layer, completed under the
  character by ``fill.pull_push``.
- An opaque image whose border is a smooth gradient (a linear or vignette-like colour
  field: B(x, y) quadratic in the canvas position, fitted to the border by least squares
  and refitted without the border pixels it misses most, where the character reaches
  the border):
  the same, with B(x, y) in place of one colour.
- Any other opaque image: no background can be told apart classically; everything is
  the character and a note says so (a learned decomposer may still find one).
- A backdrop inside the image (the paper's limitation: a sheet of paper behind a chibi
  gets animated like a body part): once the background is off, if the rim of what is
  left is again mostly one colour S, the solid, straight-edged, convex region of colour
  S joined to that rim, with a figure drawn over it, is a backdrop (``_backdrop``). It
  joins the static background layer, completed apart from the background; the
  character's rim is unmixed from whichever of the two lies next to it.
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
FIT_ROUNDS = 3  # least-squares fits of the gradient, each without the border pixels the last missed most
# A backdrop (``_backdrop``), chosen on the example over sheets of paper and against the
# corpus renders over plain colours, none of which it may fire on
# (``benchmarks/bench_stage1.py --gate``):
RIM_PX = (3.0, 6.0)  # the rim of what is left, px inside it (past the anti-aliased edge)
BACKDROP_SOLID = 0.9  # share kept by an opening 1% of the image's longer side wide, at least
BACKDROP_CONVEX = 0.9  # share of its edge on the background near its convex hull's, at least
NEAR_HULL = 0.01  # "near": within this share of the image's longer side
BACKDROP_CORNERS = 6  # corners of its convex hull, simplified to NEAR_HULL, at most (straight edges)
BACKDROP_BEHIND = 0.6  # share of the rest inside its convex hull, at least
BACKDROP_FIGURE = 0.1  # the rest's largest piece over all that the background left, at least


@dataclass
class GateResult:
    """``alpha``: (H, W) float in [0, 1], the character; ``colour``: (H, W, 3) uint8, the
    character's straight colour; ``background``: (H, W, 4) uint8 static layer or None."""

    alpha: np.ndarray
    colour: np.ndarray
    background: np.ndarray | None
    notes: list[str] = field(default_factory=list)


def gate(image: np.ndarray) -> GateResult:
    """Split ``image`` ((H, W, 4) uint8 straight alpha, canvas pixels)."""
    rgb = image[..., :3]
    alpha = image[..., 3].astype(np.float64) / 255.0
    if (image[..., 3] < 255).any():
        return GateResult(alpha, rgb.copy(), None)
    b = _background_model(rgb)
    if b is None:
        return GateResult(alpha, rgb.copy(), None, [
            "the background is neither one colour nor a smooth gradient: it is kept as part of the character"])
    rgbf = rgb.astype(np.float64)  # once: at the pixel limit each copy is 400 MB
    near = (_distance(rgb, rgbf, b) <= BG_DISTANCE).astype(np.uint8)
    _, labels = cv2.connectedComponents(near, connectivity=4)
    edge_labels = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    bg = np.isin(labels, edge_labels[edge_labels > 0]) & (near > 0)
    if bg.all():
        return GateResult(np.zeros_like(alpha), rgb.copy(), None,
                          ["the image is a single colour: no character found"])
    found = _backdrop(rgbf, bg, b, rgb)
    if found is None:
        return _split(rgb, bg, b, rgbf=rgbf)
    sheet, hull = found
    # completed apart, so the table's colour never bleeds into the sheet under the figure
    fill = np.where(hull[..., None], pull_push(rgbf, sheet), pull_push(rgbf, bg))
    bg = bg | sheet
    fill[bg] = rgbf[bg]
    g = _split(rgb, bg, fill, fill, rgbf)
    g.notes.append(f"a flat backdrop behind the character ({sheet.mean():.0%} of the image, "
                   "colour #" + "".join(f"{int(c):02x}" for c in np.median(rgb[sheet], 0))
                   + ") is kept static with the background")
    return g


def _distance(rgb: np.ndarray, rgbf: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(H, W) float64: ``np.linalg.norm(rgbf - b, axis=-1)``, ``rgbf`` the float64 copy of
    ``rgb`` (H, W, 3) uint8. For one colour ``b`` (3,), from a table of the 256 squared
    differences a channel: the same sums in the same order, without the (H, W, 3)
    temporaries."""
    if b.ndim != 1:
        return np.linalg.norm(rgbf - b, axis=-1)
    levels = np.arange(256, dtype=np.float64)
    sq = [(levels - b[k]) ** 2 for k in range(3)]
    total = sq[0][rgb[..., 0]]
    total += sq[1][rgb[..., 1]]
    total += sq[2][rgb[..., 2]]
    return np.sqrt(total, out=total)


def _background_model(rgb: np.ndarray) -> np.ndarray | None:
    """The border's background colour: (3,) when the border is one colour, else
    (H, W, 3) when it is a smooth gradient, else None."""
    h, w = rgb.shape[:2]
    ys = np.r_[np.zeros(w), np.full(w, h - 1), np.arange(h), np.arange(h)]
    xs = np.r_[np.arange(w), np.arange(w), np.zeros(h), np.full(h, w - 1)]
    border = rgb[ys.astype(int), xs.astype(int)].astype(np.float64)
    b = np.median(border, axis=0)
    if (np.linalg.norm(border - b, axis=1) <= BG_DISTANCE).mean() >= UNIFORM_BORDER:
        return b
    def unit(i, n):  # pixel index -> canvas position in [-1, 1]
        return 2 * i / max(n - 1, 1) - 1

    u, v = unit(xs, w), unit(ys, h)
    a = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)
    keep = np.ones(len(border), bool)
    for _ in range(FIT_ROUNDS):
        coef, *_ = np.linalg.lstsq(a[keep], border[keep], rcond=None)
        miss = np.linalg.norm(a @ coef - border, axis=1)
        keep = miss <= max(BG_DISTANCE, np.quantile(miss, UNIFORM_BORDER))
    if (miss <= BG_DISTANCE).mean() < UNIFORM_BORDER:
        return None
    # term by term over broadcast rows and columns: the (H, W, 6) basis would be 800 MB
    # at the size limit
    c = coef.astype(np.float32)
    u = unit(np.arange(w), w).astype(np.float32)[None, :, None]
    v = unit(np.arange(h), h).astype(np.float32)[:, None, None]
    return c[0] + c[1] * u + c[2] * v + c[3] * u * u + c[4] * u * v + c[5] * v * v


def _backdrop(rgb: np.ndarray, bg: np.ndarray, b: np.ndarray,
              rgb8: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """A flat-coloured backdrop (a sheet of paper, a card, a panel) inside what the
    background ``bg`` leaves: (H, W) bool its visible pixels, with the anti-aliased seam
    between it and the background (colours on the line from B to its colour S), and
    (H, W) bool its convex hull (where it lies, seen or hidden); None when there is
    none. ``rgb`` (H, W, 3) float64 on the 0-255 scale (``rgb8``: the same as uint8, if
    at hand); ``b`` the background colour, (3,) or (H, W, 3)."""
    rest = (~bg).astype(np.uint8)
    depth = cv2.distanceTransform(rest, cv2.DIST_L2, 5)
    rim = (depth >= RIM_PX[0]) & (depth < RIM_PX[1])
    if rim.sum() < 16:
        return None
    s = np.median(rgb[rim], axis=0)
    dist = np.linalg.norm(rgb - s, axis=-1) if rgb8 is None else _distance(rgb8, rgb, s)
    near = (dist <= BG_DISTANCE) & (rest > 0)
    if (near[rim]).mean() < UNIFORM_BORDER:
        return None
    _, labels = cv2.connectedComponents(near.astype(np.uint8), connectivity=4)
    sheet = np.isin(labels, np.unique(labels[rim & near])) & near
    side = max(rgb.shape[:2])
    r = max(2, round(0.005 * side))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    if (cv2.morphologyEx(sheet.astype(np.uint8), cv2.MORPH_OPEN, disk) > 0).sum() < BACKDROP_SOLID * sheet.sum():
        return None  # thin: an outline, a stripe
    corners = cv2.convexHull(np.argwhere(sheet)[:, ::-1].astype(np.int32))
    if len(cv2.approxPolyDP(corners, NEAR_HULL * side, True)) > BACKDROP_CORNERS:
        return None  # round: a body, a face, not a sheet
    hull = np.zeros(bg.shape, np.uint8)
    cv2.fillPoly(hull, [corners], 1)
    # its pixels within the opening's width of the background: past a compressed seam
    edge = sheet & (cv2.dilate(bg.astype(np.uint8), disk) > 0)
    if not edge.any() or (cv2.distanceTransform(hull, cv2.DIST_L2, 5)[edge] <= NEAR_HULL * side).mean() < BACKDROP_CONVEX:
        return None  # its outer edge is not convex: a garment, a cape, not a sheet
    character = (rest > 0) & ~sheet
    n, _, stats, _ = cv2.connectedComponentsWithStats(character.astype(np.uint8), connectivity=8)
    if n < 2 or stats[1:, cv2.CC_STAT_AREA].max() < BACKDROP_FIGURE * rest.sum():
        return None  # only small marks on it: a flat body with a face drawn on, not a figure
    if (character & (hull > 0)).sum() < BACKDROP_BEHIND * character.sum():
        return None  # the rest is not drawn over it
    # the seam: pixels next to both that mix B and S
    beside = cv2.dilate(sheet.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    seam = character & beside & (cv2.dilate(bg.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
    bb = b if b.ndim == 1 else b[seam]
    return sheet | _on_segment(rgb[seam], bb, s, seam), hull > 0


def _on_segment(c: np.ndarray, b: np.ndarray, s: np.ndarray, where: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of ``where`` whose colours ``c`` (n, 3) lie within
    ``BG_DISTANCE`` of the segment from ``b`` ((3,) or (n, 3)) to ``s`` (3,)."""
    d = s - b
    t = np.clip(((c - b) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-9), 0, 1)
    out = np.zeros_like(where)
    out[where] = np.linalg.norm(c - (b + t[..., None] * d), axis=-1) <= BG_DISTANCE
    return out


def _split(rgb: np.ndarray, bg: np.ndarray, b: np.ndarray, fill: np.ndarray | None = None,
           rgbf: np.ndarray | None = None) -> GateResult:
    """The character is everything but ``bg``; its 2-px rim gets a soft alpha from its
    colour distance to the background colour ``b`` ((3,) or (H, W, 3)) and is unmixed
    from it. ``fill``: (H, W, 3) the background's colour everywhere, hidden pixels
    completed (default: the pull-push fill of ``bg``); ``rgbf``: ``rgb`` as float64, if
    at hand."""
    alpha = (~bg).astype(np.float64)
    if fill is None:  # before the rim is unmixed: the fill reads the image as it is
        fill = pull_push(rgb.astype(np.float64) if rgbf is None else rgbf, bg)
    ring = cv2.dilate(bg.astype(np.uint8), np.ones((2 * EDGE_PX + 1,) * 2, np.uint8)) > 0
    rim = ring & ~bg
    b_rim = b if b.ndim == 1 else b[rim]
    c_rim = rgb[rim].astype(np.float64)
    a = np.clip(np.linalg.norm(c_rim - b_rim, axis=-1) / EDGE_DISTANCE, 1.0 / 255.0, 1.0)
    alpha[rim] = a
    colour = rgb.copy()  # unchanged but on the rim
    colour[rim] = np.round(np.clip(b_rim + (c_rim - b_rim) / a[:, None], 0, 255)).astype(np.uint8)
    background = np.empty(rgb.shape[:2] + (4,), np.uint8)
    background[..., :3] = np.round(fill).clip(0, 255)
    background[..., 3] = 255
    return GateResult(alpha, colour, background)
