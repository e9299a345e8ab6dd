"""Per-layer descriptors for the layer recogniser: what a layer's pixels show, where it sits
in the character, and what lies above and below it. No layer name enters.

Every layer is rasterised onto a working canvas whose longer side is ``WORK`` pixels (the
canvas scaled uniformly), composited back to front, and described in the *character
frame*: x and y in units of the character's height (the height of the composite's
alpha box, background layers left out), measured from the top of that box (y down) and
from the character's vertical axis (x right, the alpha-weighted mean column of the
upper third of the character, where the head is). Sizes are in the same unit.

``stack_features`` returns ``(L, N_BASE)`` float32; ``face_features`` adds the
descriptors relative to a face box that the first recognition pass found.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Longer side of the working canvas, pixels. An eye of a 2048-px character is ~11 px.
WORK = 384
#: Side of the per-layer shape tile (alpha occupancy of the layer's square box).
SHAPE = 6
#: Side of the colour sample a layer's statistics are taken over, pixels.
COLOUR_SIDE = 64

_NAMES_GEOMETRY = (
    "cx", "cy", "x0", "x1", "y0", "y1", "w", "h", "log_area", "fill", "log_aspect", "abs_cx",
    "depth", "visible", "on_below", "n_above", "n_inside", "components", "solidity",
    "partner", "partner_dy",
)
_NAMES_COLOUR = (
    "r", "g", "b", "lum_std", "sat", "val", "hue_cos", "hue_sin", "dark", "white", "skin",
    "vivid", "contrast_below", "below_lum", "edge_dark",
)
BASE_NAMES: tuple[str, ...] = _NAMES_GEOMETRY + _NAMES_COLOUR + tuple(f"shape{i}" for i in range(SHAPE * SHAPE))
N_BASE = len(BASE_NAMES)
FACE_NAMES: tuple[str, ...] = ("f_dx", "f_dy", "f_log_w", "f_log_h", "f_inside", "f_covers", "f_found")
N_FACE = len(FACE_NAMES)


@dataclass
class Raster:
    """One layer on the working canvas: ``alpha`` (h, w) float32 in [0, 1] and ``rgb``
    (h, w, 3) float32 straight colour in [0, 1], both cropped to the layer's box whose
    top-left is ``(x, y)`` working pixels."""

    x: int
    y: int
    alpha: np.ndarray
    rgb: np.ndarray


@dataclass
class Frame:
    """The character frame on the working canvas: ``top`` (working pixels), ``axis`` x
    (working pixels), ``height`` (working pixels, > 0)."""

    top: float
    axis: float
    height: float


def rasterise(texture: np.ndarray, box: tuple[int, int, int, int], scale: float) -> Raster:
    """A layer (straight RGBA uint8 ``texture`` at canvas-pixel ``box``) scaled by
    ``scale`` onto the working canvas."""
    bx, by, bw, bh = box
    x0, y0 = int(np.floor(bx * scale)), int(np.floor(by * scale))
    x1, y1 = max(x0 + 1, int(np.ceil((bx + bw) * scale))), max(y0 + 1, int(np.ceil((by + bh) * scale)))
    tw, th = x1 - x0, y1 - y0
    if texture.shape[1] > 4 * tw and texture.shape[0] > 4 * th:
        # a large texture is first shrunk in uint8 to twice the target size (a float copy
        # of a 4096^2 texture is 268 MB); the colour bleeding this allows stays sub-pixel
        texture = cv2.resize(texture, (2 * tw, 2 * th), interpolation=cv2.INTER_AREA)
    tex = texture.astype(np.float32) / 255.0
    # premultiplied resampling keeps transparent pixels' colour from bleeding in
    pm = np.concatenate([tex[..., :3] * tex[..., 3:4], tex[..., 3:4]], axis=2)
    small = cv2.resize(pm, (tw, th), interpolation=cv2.INTER_AREA).reshape(th, tw, 4)
    a = np.clip(small[..., 3], 0.0, 1.0)
    rgb = small[..., :3] / np.maximum(a[..., None], 1e-6)
    return Raster(x0, y0, a, np.clip(rgb, 0.0, 1.0))


def _window(r: Raster, H: int, W: int):
    """Slices of the working canvas and of the raster where they overlap."""
    cx0, cy0 = max(r.x, 0), max(r.y, 0)
    cx1, cy1 = min(r.x + r.alpha.shape[1], W), min(r.y + r.alpha.shape[0], H)
    if cx1 <= cx0 or cy1 <= cy0:
        return None
    return (slice(cy0, cy1), slice(cx0, cx1)), (slice(cy0 - r.y, cy1 - r.y), slice(cx0 - r.x, cx1 - r.x))


def _hsv(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) RGB in [0, 1] -> (N, 3) hue in degrees [0, 360), saturation, value."""
    hsv = cv2.cvtColor(rgb.reshape(-1, 1, 3).astype(np.float32), cv2.COLOR_RGB2HSV).reshape(-1, 3)
    return hsv


def _colour(texture: np.ndarray) -> np.ndarray:
    """Colour statistics of the opaque pixels of a straight RGBA uint8 texture:
    mean R, G, B, luminance spread, mean saturation and value, saturation-weighted hue
    (cos, sin), fractions dark / white / skin-toned / vivid, and the fraction of dark
    pixels on the alpha boundary (an outline)."""
    h, w = texture.shape[:2]
    f = COLOUR_SIDE / max(h, w)
    t = texture
    if f < 1.0:
        t = cv2.resize(texture, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
    a = t[..., 3] > 127
    if not a.any():
        a = t[..., 3] > 0
    if not a.any():
        return np.zeros(13, np.float32)
    rgb = t[..., :3][a].astype(np.float32) / 255.0
    hsv = _hsv(rgb)
    hue, sat, val = np.deg2rad(hsv[:, 0]), hsv[:, 1], hsv[:, 2]
    lum = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
    wsum = max(float(sat.sum()), 1e-6)
    deg = hsv[:, 0]
    skin = ((deg < 45) | (deg > 340)) & (sat > 0.06) & (sat < 0.6) & (val > 0.55)
    edge = a & ~cv2.erode(a.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    edge_rgb = t[..., :3][edge].astype(np.float32) / 255.0
    edge_dark = float((edge_rgb.max(axis=1) < 0.3).mean()) if len(edge_rgb) else 0.0
    return np.array([
        *rgb.mean(axis=0), lum.std(), sat.mean(), val.mean(),
        float((np.cos(hue) * sat).sum() / wsum), float((np.sin(hue) * sat).sum() / wsum),
        float((val < 0.3).mean()), float(((val > 0.85) & (sat < 0.15)).mean()), float(skin.mean()),
        float((sat > 0.5).mean()), edge_dark,
    ], np.float32)


def _shape(alpha: np.ndarray) -> np.ndarray:
    """``SHAPE`` x ``SHAPE`` alpha occupancy of the layer's box padded to a square."""
    h, w = alpha.shape
    side = max(h, w)
    sq = np.zeros((side, side), np.float32)
    sq[(side - h) // 2:(side - h) // 2 + h, (side - w) // 2:(side - w) // 2 + w] = alpha
    return cv2.resize(sq, (SHAPE, SHAPE), interpolation=cv2.INTER_AREA).reshape(-1)


def _solidity_components(mask: np.ndarray) -> tuple[float, float]:
    m = mask.astype(np.uint8)
    n, _ = cv2.connectedComponents(m)
    pts = cv2.findNonZero(m)
    if pts is None:
        return 0.0, 0.0
    hull = cv2.convexHull(pts)
    area = float(cv2.contourArea(hull))
    return float(min(1.0, m.sum() / max(area, 1.0))), float(np.log1p(max(n - 1, 0)))


def character_frame(acc: np.ndarray) -> Frame:
    """The character frame from ``acc`` (H, W), the composite alpha of the stack's
    non-background layers on the working canvas."""
    H, W = acc.shape
    rows = np.nonzero(acc.max(axis=1) > 0.5)[0]
    if rows.size == 0:
        return Frame(0.0, W / 2.0, float(max(H, 1)))
    top, bottom = float(rows[0]), float(rows[-1] + 1)
    upper = acc[int(top):int(top + (bottom - top) / 3.0) + 1]
    col = upper.sum(axis=0)
    axis = float((col * np.arange(W)).sum() / col.sum()) if col.sum() > 0 else W / 2.0
    return Frame(top, axis, max(bottom - top, 1.0))


def is_background(rasters: list[Raster], H: int, W: int) -> np.ndarray:
    """(L,) bool: layers that fill most of the canvas (a backdrop, a frame), left out of
    the character frame."""
    out = np.zeros(len(rasters), bool)
    for i, r in enumerate(rasters):
        out[i] = r.alpha.sum() > 0.6 * H * W
    return out


@dataclass
class Described:
    """An ordered stack described: ``base`` (L, N_BASE) float32 (columns ``BASE_NAMES``);
    on the working canvas: the layers' ``rasters``, each layer's ``visible`` weight (its
    alpha times what the layers above leave uncovered, cropped like its raster), the
    ``composite`` (H, W, 4) uint8 straight RGBA of the whole stack, and the ``frame``."""

    base: np.ndarray
    rasters: list[Raster]
    visible: list[np.ndarray]
    composite: np.ndarray
    frame: Frame


def stack_features(textures: list[np.ndarray], boxes: list[tuple[int, int, int, int]],
                   width: int, height: int) -> Described:
    """Descriptors of an ordered stack (back to front). ``textures``: straight RGBA uint8;
    ``boxes``: (x, y, w, h) canvas pixels; ``width``, ``height``: the canvas, pixels."""
    L = len(textures)
    scale = WORK / max(width, height, 1)
    W, H = max(1, int(np.ceil(width * scale))), max(1, int(np.ceil(height * scale)))
    rasters = [rasterise(t, b, scale) for t, b in zip(textures, boxes)]
    background = is_background(rasters, H, W)
    out = np.zeros((L, N_BASE), np.float32)
    vis_w = [np.zeros_like(r.alpha) for r in rasters]
    # what lies below each layer (colour and coverage), back to front; on the way, the
    # composite alpha of the non-background layers, which gives the character frame
    comp = np.ones((H, W, 3), np.float32)
    acc = np.zeros((H, W), np.float32)
    acc_char = np.zeros((H, W), np.float32)
    below_cov, below_lum, contrast = np.zeros(L), np.zeros(L), np.zeros(L)
    wins = [_window(r, H, W) for r in rasters]
    lum_w = np.array([0.299, 0.587, 0.114], np.float32)
    for i, (r, win) in enumerate(zip(rasters, wins)):
        if win is None:
            continue
        c, s = win
        a, rgb = r.alpha[s], r.rgb[s]
        tot = max(float(a.sum()), 1e-6)
        cov = acc[c]
        below_cov[i] = float((a * cov).sum() / tot)
        under = comp[c]
        wgt = a * cov
        if wgt.sum() > 1e-6:
            below_lum[i] = float(((under @ lum_w) * wgt).sum() / wgt.sum())
            contrast[i] = float((np.abs(rgb - under).mean(axis=2) * wgt).sum() / wgt.sum())
        comp[c] = under * (1.0 - a[..., None]) + rgb * a[..., None]
        acc[c] = cov + a - cov * a
        if not background[i]:
            acc_char[c] = acc_char[c] + a - acc_char[c] * a
    frame = character_frame(acc_char)
    if L == 0:
        return Described(out, rasters, vis_w, np.zeros((H, W, 4), np.uint8), frame)
    # what covers each layer, front to back
    above = np.zeros((H, W), np.float32)
    visible = np.zeros(L)
    boxes_w = np.zeros((L, 4))  # x0, y0, x1, y1 working pixels of the alpha > 0.5 content
    for i in range(L - 1, -1, -1):
        win = wins[i]
        if win is None:
            continue
        c, s = win
        a = rasters[i].alpha[s]
        tot = max(float(a.sum()), 1e-6)
        vis_w[i][s] = a * (1.0 - above[c])
        visible[i] = float(vis_w[i][s].sum() / tot)
        above[c] = above[c] + a - above[c] * a
    hc = frame.height
    centres = np.zeros((L, 2))
    areas = np.zeros(L)
    for i, r in enumerate(rasters):
        a = r.alpha
        tot = float(a.sum())
        mask = a > 0.5 if (a > 0.5).any() else a > 0.02
        ys, xs = np.nonzero(mask)
        if tot <= 1e-6 or ys.size == 0:
            continue
        gy, gx = np.mgrid[0:a.shape[0], 0:a.shape[1]]
        cx = float((a * gx).sum() / tot) + r.x + 0.5
        cy = float((a * gy).sum() / tot) + r.y + 0.5
        centres[i] = (cx, cy)
        areas[i] = tot
        boxes_w[i] = (xs.min() + r.x, ys.min() + r.y, xs.max() + 1 + r.x, ys.max() + 1 + r.y)
        sol, comps = _solidity_components(mask)
        bw, bh = boxes_w[i, 2] - boxes_w[i, 0], boxes_w[i, 3] - boxes_w[i, 1]
        out[i, :19] = (
            (cx - frame.axis) / hc, (cy - frame.top) / hc,
            (boxes_w[i, 0] - frame.axis) / hc, (boxes_w[i, 2] - frame.axis) / hc,
            (boxes_w[i, 1] - frame.top) / hc, (boxes_w[i, 3] - frame.top) / hc,
            bw / hc, bh / hc, np.log(tot / hc**2 + 1e-6), tot / max(bw * bh, 1.0), np.log(bw / bh),
            abs(cx - frame.axis) / hc, i / max(L - 1, 1), visible[i], below_cov[i], 0.0, 0.0, comps, sol,
        )
        out[i, len(_NAMES_GEOMETRY) + 12] = contrast[i]
        out[i, len(_NAMES_GEOMETRY) + 13] = below_lum[i]
        out[i, len(_NAMES_GEOMETRY) + len(_NAMES_COLOUR):] = _shape(a)
    # overlaps: how many layers above cover part of this one; how many lie inside its box
    ix0, iy0, ix1, iy1 = boxes_w.T
    for i in range(L):
        if areas[i] == 0:
            continue
        ox = np.clip(np.minimum(ix1, ix1[i]) - np.maximum(ix0, ix0[i]), 0, None)
        oy = np.clip(np.minimum(iy1, iy1[i]) - np.maximum(iy0, iy0[i]), 0, None)
        inter = ox * oy
        own = max((ix1[i] - ix0[i]) * (iy1[i] - iy0[i]), 1.0)
        others = np.maximum((ix1 - ix0) * (iy1 - iy0), 1.0)
        above_i = np.arange(L) > i
        out[i, 15] = np.log1p(((inter > 0.1 * own) & above_i).sum())
        inside = (inter > 0.8 * others) & (np.arange(L) != i) & (areas > 0)
        out[i, 16] = np.log1p(inside.sum())
        # a mirror partner: a layer of similar size on the other side of the axis
        mx = 2.0 * frame.axis - centres[:, 0]
        d = (np.abs(mx - centres[i, 0]) + np.abs(centres[:, 1] - centres[i, 1])) / hc
        size = np.abs(np.log((areas + 1e-6) / (areas[i] + 1e-6)))
        ok = (np.arange(L) != i) & (areas > 0) & (np.abs(centres[:, 0] - frame.axis) > 0.01 * hc)
        if ok.any() and abs(centres[i, 0] - frame.axis) > 0.01 * hc:
            score = np.where(ok, np.exp(-d / 0.03) * np.exp(-size), 0.0)
            j = int(np.argmax(score))
            out[i, 19] = score[j]
            out[i, 20] = (centres[j, 1] - centres[i, 1]) / hc if score[j] > 0.05 else 0.0
    for i, t in enumerate(textures):
        col = _colour(t)
        g = len(_NAMES_GEOMETRY)
        out[i, g:g + 12] = col[:12]
        out[i, g + 14] = col[12]
    # comp is the stack over white: take the white back out for the straight composite
    colour = np.clip((comp - (1.0 - acc[..., None])) / np.maximum(acc[..., None], 1e-6), 0.0, 1.0)
    composite = np.concatenate([colour, acc[..., None]], axis=2)
    return Described(out, rasters, vis_w, np.round(composite * 255).astype(np.uint8), frame)


def face_features(base: np.ndarray, face: np.ndarray | None) -> np.ndarray:
    """(L, N_FACE): each layer relative to the face box ``face`` = (x0, y0, x1, y1) in the
    character frame (the units of ``base``'s x0/x1/y0/y1 columns); zeros and ``f_found``
    = 0 when no face was found."""
    out = np.zeros((len(base), N_FACE), np.float32)
    if face is None or len(base) == 0:
        return out
    fx0, fy0, fx1, fy1 = face
    fw, fh = max(fx1 - fx0, 1e-3), max(fy1 - fy0, 1e-3)
    cx, cy = base[:, 0], base[:, 1]
    x0, x1, y0, y1 = base[:, 2], base[:, 3], base[:, 4], base[:, 5]
    w, h = np.maximum(x1 - x0, 1e-4), np.maximum(y1 - y0, 1e-4)
    ox = np.clip(np.minimum(x1, fx1) - np.maximum(x0, fx0), 0, None)
    oy = np.clip(np.minimum(y1, fy1) - np.maximum(y0, fy0), 0, None)
    inter = ox * oy
    out[:, 0] = (cx - (fx0 + fx1) / 2) / fh
    out[:, 1] = (cy - (fy0 + fy1) / 2) / fh
    out[:, 2] = np.log(w / fw)
    out[:, 3] = np.log(h / fh)
    out[:, 4] = inter / (w * h)
    out[:, 5] = inter / (fw * fh)
    out[:, 6] = 1.0
    return out


def overlaps(rasters: list[Raster]) -> np.ndarray:
    """(L, L) float32: ``[i, j]`` the fraction of layer i's alpha mass that layer j covers
    (working canvas; 0 on the diagonal)."""
    L = len(rasters)
    out = np.zeros((L, L), np.float32)
    box = np.array([(r.x, r.y, r.x + r.alpha.shape[1], r.y + r.alpha.shape[0]) for r in rasters]).reshape(-1, 4)
    mass = np.array([max(float(r.alpha.sum()), 1e-6) for r in rasters])
    for i in range(L):
        x0 = np.maximum(box[:, 0], box[i, 0])
        y0 = np.maximum(box[:, 1], box[i, 1])
        x1 = np.minimum(box[:, 2], box[i, 2])
        y1 = np.minimum(box[:, 3], box[i, 3])
        for j in np.nonzero((x1 > x0) & (y1 > y0))[0]:
            if j <= i:
                continue
            ri, rj = rasters[i], rasters[j]
            ai = ri.alpha[y0[j] - ri.y:y1[j] - ri.y, x0[j] - ri.x:x1[j] - ri.x]
            aj = rj.alpha[y0[j] - rj.y:y1[j] - rj.y, x0[j] - rj.x:x1[j] - rj.x]
            both = float((ai * aj).sum())
            out[i, j], out[j, i] = both / mass[i], both / mass[j]
    return out


def context_features(cover: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """(L, 2 * C): what the layers *below* each layer are (the class probabilities
    ``probs`` (L, C) of the layers it lies on, weighted by how much of it each covers),
    then the same for the layers *above* it. ``cover``: ``overlaps`` of the stack."""
    L = len(cover)
    below = np.tril(np.ones((L, L), bool), -1)  # j < i: j is drawn below i
    above = ~below & ~np.eye(L, dtype=bool)
    return np.concatenate([(cover * below) @ probs, (cover * above) @ probs], axis=1).astype(np.float32)
