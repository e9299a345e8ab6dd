"""Silhouette extraction shared by the generated mesh and the artist-mesh extension.

Frame: *layer-texture pixels*, x right, y down, origin at the top-left corner of the
texture, so the centre of texel (row r, column c) is (c + 0.5, r + 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

# Masks whose content box is longer than this are max-pooled before dilation and contour
# extraction, so an 8192^2 layer costs what a 1024^2 one does (the mesh has ~100 vertices:
# sub-block detail of the outline cannot be represented in it anyway).
MAX_MASK_SIDE = 1024


@dataclass
class Silhouette:
    """The dilated content of one layer, possibly at reduced resolution.

    contours: external contours of the dilated mask, each (n, 2) float64 texture pixels
        (the centres of the outermost dilated texels, clipped to the texture's extent
        [0, w] x [0, h]), in OpenCV's order.
    content: (hr, wr) bool, undilated content at reduced resolution.
    dilated: (hr, wr) bool, dilated content at reduced resolution.
    scale: texture pixels per reduced texel (1 when not reduced).
    origin: texture-pixel position of the reduced grid's top-left corner.
    margin_px: how far, at least, the contours lie outside the content, texture pixels
        (the dilation; less half a block when reduced).
    """

    contours: list[np.ndarray]
    content: np.ndarray
    dilated: np.ndarray
    scale: int
    origin: tuple[float, float]
    margin_px: float

    def lookup(self, mask: np.ndarray, pts_px: np.ndarray) -> np.ndarray:
        """Value of a reduced-resolution mask at texture-pixel points (n, 2); False outside."""
        if len(pts_px) == 0:
            return np.zeros(0, bool)
        q = np.floor((pts_px - np.asarray(self.origin)) / self.scale).astype(np.int64)
        h, w = mask.shape
        ok = (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
        out = np.zeros(len(pts_px), bool)
        out[ok] = mask[q[ok, 1], q[ok, 0]]
        return out

    @property
    def content_area_px(self) -> float:
        return float(np.count_nonzero(self.content)) * self.scale * self.scale


def content_mask(alpha: np.ndarray, threshold: int) -> np.ndarray:
    """alpha (h, w) uint8 -> (h, w) uint8 mask, 255 where alpha > threshold."""
    alpha = np.ascontiguousarray(alpha, np.uint8)
    # NumPy, not cv2.compare: OpenCV reads a 1x1 array as a scalar and refuses it.
    return np.where(alpha > threshold, np.uint8(255), np.uint8(0))


def silhouette(alpha: np.ndarray, threshold: int, dilate_px: int) -> Silhouette | None:
    """Content (alpha > threshold) dilated by ``dilate_px`` texture pixels; None when empty."""
    if alpha.ndim != 2:
        raise ValueError(f"alpha must be (h, w), got shape {alpha.shape}")
    mask = content_mask(alpha, threshold)
    x0, y0, bw, bh = cv2.boundingRect(mask)
    if bw == 0 or bh == 0:
        return None
    crop = mask[y0:y0 + bh, x0:x0 + bw]
    s = max(1, math.ceil(max(bw, bh) / MAX_MASK_SIDE))
    if s > 1:
        # Max-pool (a block is content if any texel in it is): pad to whole blocks, then
        # INTER_AREA averages each block exactly and "> 0" keeps any content.
        ph, pw = -bh % s, -bw % s
        crop = cv2.copyMakeBorder(crop, 0, ph, 0, pw, cv2.BORDER_CONSTANT, value=0)
        crop = cv2.resize(crop, (crop.shape[1] // s, crop.shape[0] // s),
                          interpolation=cv2.INTER_AREA)
        crop = cv2.compare(crop, 0, cv2.CMP_GT)
        # Block centres sit up to s/2 from the content they stand for: one more block of
        # dilation keeps the outline outside it.
        r = math.ceil(dilate_px / s) + 1
    else:
        r = int(dilate_px)
    pad = r + 1
    crop = cv2.copyMakeBorder(crop, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    if r > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        dil = cv2.dilate(crop, k)
    else:
        dil = crop
    found, _ = cv2.findContours(dil, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    ox, oy = x0 - pad * s, y0 - pad * s
    # Clipped to the texture: a mesh never reaches past its texture's edge (UVs in [0, 1]).
    h, w = alpha.shape
    contours = [np.clip((c.reshape(-1, 2).astype(np.float64) + 0.5) * s + (ox, oy), (0, 0), (w, h))
                for c in found]
    margin = float(dilate_px) if s == 1 else (r - 0.5) * s
    return Silhouette(contours, crop > 0, dil > 0, s, (float(ox), float(oy)), margin)


def arc_length(c: np.ndarray) -> float:
    """Perimeter of a closed contour (n, 2), in its own units."""
    if len(c) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(c, axis=0, append=c[:1]), axis=1).sum())


def sample_closed(c: np.ndarray, k: int) -> np.ndarray:
    """k points of a closed contour at equal arc-length steps, snapped to contour points
    (so they sit exactly on the rim), starting at the contour's first point."""
    n = len(c)
    if k >= n:
        return c.copy()
    seg = np.linalg.norm(np.diff(c, axis=0, append=c[:1]), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    t = np.arange(k) * (cum[-1] + seg[-1]) / k
    idx = np.searchsorted(cum, t, side="left")
    idx = np.clip(idx, 0, n - 1)
    prev = np.clip(idx - 1, 0, n - 1)
    idx = np.where(np.abs(cum[prev] - t) < np.abs(cum[idx] - t), prev, idx)
    return c[np.unique(idx)]


def allocate(lengths: np.ndarray, counts: np.ndarray, total: int, floor: int = 3) -> np.ndarray:
    """Split ``total`` samples over contours proportionally to arc length.

    Longest first, each contour that gets any gets at least ``floor`` (a triangle's worth,
    or all its points if it has fewer); when the budget cannot give every contour its
    floor, the shortest ones get none (``hull_points`` keeps them covered). The rest goes
    by largest remainder, never more than a contour's point count.
    """
    lengths = np.asarray(lengths, np.float64)
    counts = np.asarray(counts, np.int64)
    alloc = np.zeros(len(lengths), np.int64)
    left = int(total)
    for i in np.argsort(-lengths, kind="stable"):
        f = min(floor, int(counts[i]))
        if f > left:
            break
        alloc[i] = f
        left -= f
    sel = alloc > 0
    if left > 0 and sel.any() and lengths[sel].sum() > 0:
        share = np.where(sel, lengths, 0.0) * left / lengths[sel].sum()
        extra = np.floor(share).astype(np.int64)
        rem = left - int(extra.sum())
        order = np.argsort(-(share - extra), kind="stable")
        extra[order[:rem]] += 1
        alloc = np.minimum(alloc + extra, counts)
    return alloc


def hull_points(all_pts: np.ndarray, chosen: np.ndarray, tol: float,
                size: tuple[float, float] | None = None) -> np.ndarray:
    """Vertices of the convex hull of ``all_pts`` that lie more than ``tol`` outside the
    convex hull of ``chosen``. With every Delaunay face kept, the mesh footprint is the
    hull of its vertices, so adding these keeps every contour (also one too short to get
    samples) inside the mesh up to ``tol``. Hull vertices on the border of a texture of
    ``size`` (w, h) get no tolerance: content clipped there has no dilation margin."""
    if len(all_pts) < 3:
        return all_pts.copy()
    ha = cv2.convexHull(all_pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    if len(chosen) < 3:
        return ha
    hc = cv2.convexHull(chosen.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    if len(hc) < 3:
        return ha
    e = np.roll(hc, -1, axis=0) - hc
    area2 = np.sum(hc[:, 0] * np.roll(hc[:, 1], -1) - np.roll(hc[:, 0], -1) * hc[:, 1])
    normal = np.stack([e[:, 1], -e[:, 0]], axis=1) * np.sign(area2)  # outward
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    d = ((ha[:, None, :] - hc[None, :, :]) * normal[None]).sum(-1).max(axis=1)
    t = np.full(len(ha), float(tol))
    if size is not None:
        on_border = (ha <= 0).any(axis=1) | (ha >= np.asarray(size, np.float64)).any(axis=1)
        t[on_border] = 1e-6
    return ha[d > t]
