"""Drawing atlas triangles into canvas space: the layer textures of an imported rig and
the source composite the import is checked against.

Frames: destination points in *target pixels* (the rig canvas, x right, y down, pixel
(i, j) covers [j, j+1] x [i, i+1]); UVs in atlas image space, v down. Sampling is
bilinear on premultiplied colour (no dark fringes), from an atlas level whose texel
density is close to the target's (box-filtered halvings), so shrinking does not alias.
"""

from __future__ import annotations

import cv2
import numpy as np

from bunraku.geometry import triangle_cross

_SHIFT = 8  # sub-pixel bits for cv2.fillConvexPoly
_FAR = float(1 << 20)  # px: beyond any output, within int32 at _SHIFT bits
#: Pixels per strip where a whole-box step would hold several float temporaries per
#: pixel: strips bound memory by this, not by the box (results are per pixel, the same).
_STRIP_PX = 1 << 20
#: Side of the square tiles a layer is sampled in (see :func:`warp`).
_TILE = 1024


def _strips(r0: int, r1: int, width: int):
    """(start, stop) row ranges covering [r0, r1), about _STRIP_PX pixels each."""
    step = max(1, _STRIP_PX // max(1, width))
    for s in range(r0, r1, step):
        yield s, min(s + step, r1)


def _premultiplied(rgba: np.ndarray) -> np.ndarray:
    """uint8 straight RGBA -> float32 premultiplied in [0, 1] (the same values for any
    crop of the image as for the whole)."""
    a = rgba.astype(np.float32)
    a /= 255.0  # in place: one float copy, not two
    a[..., :3] *= a[..., 3:4]
    return a


class Atlas:
    """One atlas image, premultiplied float32, with lazily built halvings.

    Level 0 stays the decoded uint8 (an 8192^2 atlas: 256 MiB, where float32 would be
    1 GiB) and is converted only region by region (:meth:`region`); level 1 is built from
    it in row strips when both sides are even (an exact halving averages 2x2 blocks, so
    the strips give the same pixels as the whole), coarser levels from the level above.
    """

    def __init__(self, rgba: np.ndarray):
        self._rgba = rgba  # (H, W, 4) uint8 straight alpha: level 0
        self.levels: list[np.ndarray | None] = [None]  # float32 levels; [0] is never built
        self.size = (rgba.shape[1], rgba.shape[0])  # (W, H)
        self._sat: dict[int, np.ndarray] = {}

    def coverage_table(self, k: int) -> np.ndarray:
        """Summed-area table of (alpha > 0) at level ``k``, (h+1, w+1) int32."""
        if k not in self._sat:
            alpha = self._rgba[..., 3] if k == 0 else self.level(k)[..., 3]
            self._sat[k] = cv2.integral((alpha > 0).astype(np.uint8))
        return self._sat[k]

    def available(self, k: int) -> int:
        """The level used for a request of ``k``: ``k``, or the coarsest there is (a
        level is built while both sides of the one above are at least 2)."""
        while len(self.levels) <= k:
            h, w = self.shape(len(self.levels) - 1)
            if min(h, w) < 2:
                break
            self.levels.append(self._halve(len(self.levels) - 1))
        return min(k, len(self.levels) - 1)

    def shape(self, k: int) -> tuple[int, int]:
        """(h, w) of built level ``k``."""
        return self._rgba.shape[:2] if k == 0 else self.levels[k].shape[:2]

    def _halve(self, k: int) -> np.ndarray:
        h, w = self.shape(k)
        if k > 0:
            return cv2.resize(self.levels[k], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        if h % 2 or w % 2:  # not an exact halving: the filter spans strip borders
            return cv2.resize(_premultiplied(self._rgba), (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        out = np.empty((h // 2, w // 2, 4), np.float32)
        step = max(2, (_STRIP_PX // max(1, w)) & ~1)
        for r in range(0, h, step):
            src = _premultiplied(self._rgba[r : r + step])
            out[r // 2 : (r + src.shape[0]) // 2] = cv2.resize(
                src, (w // 2, src.shape[0] // 2), interpolation=cv2.INTER_AREA)
        return out

    def region(self, k: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """Level ``k`` (built) over [y0, y1) x [x0, x1), premultiplied float32."""
        if k == 0:
            return _premultiplied(self._rgba[y0:y1, x0:x1])
        return self.levels[k][y0:y1, x0:x1]

    def level(self, k: int) -> np.ndarray:
        """The whole of level ``k`` (or the coarsest there is), premultiplied float32."""
        k = self.available(k)
        return _premultiplied(self._rgba) if k == 0 else self.levels[k]


def _sample(atlas: Atlas, k: int, mapx: np.ndarray, mapy: np.ndarray, drawn: np.ndarray) -> np.ndarray:
    """``cv2.remap`` of atlas level ``k`` at (mapx, mapy) (bilinear, 0 outside), reading
    only the texels the ``drawn`` pixels reach: the maps are shifted onto that crop by
    whole texels, which changes no float32 coordinate below 2^24 and so no result."""
    h, w = mapx.shape
    th, tw = atlas.shape(k)
    ok = drawn & np.isfinite(mapx) & np.isfinite(mapy)
    if not ok.any():
        return np.zeros((h, w, 4), np.float32)
    # bilinear reads texels floor(x) and floor(x) + 1 after cv2 rounds x to 1/32 texel;
    # 3 texels either side cover that
    x0 = int(np.clip(np.floor(mapx[ok].min()) - 3, 0, tw))
    x1 = int(np.clip(np.floor(mapx[ok].max()) + 4, 0, tw))
    y0 = int(np.clip(np.floor(mapy[ok].min()) - 3, 0, th))
    y1 = int(np.clip(np.floor(mapy[ok].max()) + 4, 0, th))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((h, w, 4), np.float32)
    img = atlas.region(k, x0, y0, x1, y1)
    return cv2.remap(img, mapx - np.float32(x0), mapy - np.float32(y0), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _tri_area(p: np.ndarray, tris: np.ndarray) -> float:
    return float(np.abs(triangle_cross(p, tris)).sum() / 2.0)


def warp(
    atlas: Atlas,
    uvs: np.ndarray,
    triangles: np.ndarray,
    points: np.ndarray,
    box: tuple[int, int, int, int],
) -> np.ndarray:
    """The atlas region under ``triangles`` (by ``uvs``) drawn at ``points`` (target
    pixels), over ``box`` = (x, y, w, h) target pixels. Returns (h, w, 4) float32
    premultiplied RGBA; pixels no triangle covers are 0. Overlapping triangles: the
    later one wins (as the source draws them in index order over itself, opaque art
    looks the same)."""
    x0, y0, w, h = box
    out = np.zeros((h, w, 4), np.float32)
    if triangles.size == 0 or w <= 0 or h <= 0:
        return out
    W, H = atlas.size
    src_px = np.asarray(uvs, np.float64) * (W, H)
    dst = np.asarray(points, np.float64) - (x0, y0)
    # Pick the atlas level whose texel size is closest to one target pixel.
    area_dst = _tri_area(dst, triangles)
    ratio = np.sqrt(_tri_area(src_px, triangles) / area_dst) if area_dst > 0 else 1.0
    k = atlas.available(int(max(0, np.floor(np.log2(max(ratio, 1.0))))))
    th, tw = atlas.shape(k)
    f = (tw / W, th / H)
    src = src_px * f

    # Triangles over fully transparent atlas texels (their atlas box grown by 2 texels,
    # past the bilinear footprint) draw nothing: skip them, and work only on the pixel
    # rectangle the others cover. The result is the same, much faster for big meshes
    # around small art.
    sat = atlas.coverage_table(k)
    st = src[triangles]  # (T, 3, 2) atlas pixels
    lo = np.clip(np.floor(st.min(axis=1)).astype(np.int64) - 2, 0, [tw, th])
    hi = np.clip(np.ceil(st.max(axis=1)).astype(np.int64) + 3, 0, [tw, th])
    inked = (sat[hi[:, 1], hi[:, 0]] - sat[lo[:, 1], hi[:, 0]] - sat[hi[:, 1], lo[:, 0]] + sat[lo[:, 1], lo[:, 0]]) > 0
    if not inked.any():
        return out
    # Rasterise triangle ids (id + 1, 0 = empty); OpenCV puts pixel centres at integers.
    ids = np.zeros((h, w), np.int32)
    # OpenCV's fixed-point coordinates are int32: a corrupt mesh's vertex millions of
    # pixels away is pulled in to where it still lies far off the output
    fix = np.round((np.clip(dst, -_FAR, _FAR) - 0.5) * (1 << _SHIFT)).astype(np.int32)
    for t in np.nonzero(inked)[0]:
        cv2.fillConvexPoly(ids, fix[triangles[t]], int(t) + 1, lineType=cv2.LINE_8, shift=_SHIFT)
    rows, cols = np.nonzero(ids.any(axis=1))[0], np.nonzero(ids.any(axis=0))[0]
    if rows.size == 0:
        return out
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    # Per triangle the affine map target pixel centre (x + .5, y + .5) -> atlas pixel in
    # cv2.remap's frame (texel centres at integers); row 0 sends empty pixels off-atlas.
    a, b, c = dst[triangles[:, 0]], dst[triangles[:, 1]], dst[triangles[:, 2]]
    m = np.stack([b - a, c - a], axis=-1)  # (T, 2, 2): columns e1, e2
    det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    ok = np.abs(det) > 1e-12
    inv = np.zeros_like(m)
    inv[ok, 0, 0] = m[ok, 1, 1] / det[ok]
    inv[ok, 1, 1] = m[ok, 0, 0] / det[ok]
    inv[ok, 0, 1] = -m[ok, 0, 1] / det[ok]
    inv[ok, 1, 0] = -m[ok, 1, 0] / det[ok]
    sa, sb, sc = src[triangles[:, 0]], src[triangles[:, 1]], src[triangles[:, 2]]
    s_m = np.stack([sb - sa, sc - sa], axis=-1)  # (T, 2, 2)
    lin = s_m @ inv  # src = sa + lin @ (p - a)
    off = sa - np.einsum("tij,tj->ti", lin, a - 0.5) - 0.5
    table = np.zeros((triangles.shape[0] + 1, 6), np.float32)
    table[0] = (0, 0, -10, 0, 0, -10)
    table[1:, 0:2], table[1:, 2] = lin[:, 0], off[:, 0]
    table[1:, 3:5], table[1:, 5] = lin[:, 1], off[:, 1]
    table[1:][~ok] = table[0]
    # Square tiles: the texels one tile reaches have a bounded box however the art is
    # rotated in the atlas (a row strip of a rotated mesh reaches a diagonal band).
    for s0, s1 in _strips(r0, r1, min(c1 - c0, _TILE)):
        ys = np.arange(s0, s1, dtype=np.float32)[:, None]
        for t0 in range(c0, c1, _TILE):
            t1 = min(t0 + _TILE, c1)
            idx = ids[s0:s1, t0:t1]
            xs = np.arange(t0, t1, dtype=np.float32)[None, :]
            mapx = table[idx, 0] * xs + table[idx, 1] * ys + table[idx, 2]
            mapy = table[idx, 3] * xs + table[idx, 4] * ys + table[idx, 5]
            out[s0:s1, t0:t1] = _sample(atlas, k, mapx, mapy, idx > 0)
    return out


def unpremultiply(prem: np.ndarray) -> np.ndarray:
    """(h, w, 4) float premultiplied in [0, 1] -> uint8 straight alpha."""
    res = np.zeros(prem.shape, np.uint8)
    ink = prem[..., 3] > 0
    rows, cols = np.nonzero(ink.any(axis=1))[0], np.nonzero(ink.any(axis=0))[0]
    if rows.size == 0:
        return res
    c0, c1 = cols[0], cols[-1] + 1
    for s0, s1 in _strips(int(rows[0]), int(rows[-1]) + 1, int(c1 - c0)):
        sub = prem[s0:s1, c0:c1]
        a = sub[..., 3:4]
        out = np.empty(sub.shape, np.float32)
        np.divide(sub[..., :3], np.maximum(a, 1e-6), out=out[..., :3])
        out[..., :3] *= a > 1e-6
        out[..., 3:4] = a
        out *= 255.0
        np.clip(out, 0.0, 255.0, out=out)
        res[s0:s1, c0:c1] = np.rint(out).astype(np.uint8)
    return res
