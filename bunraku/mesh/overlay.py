"""A picture of a mesh over its layer: the layer on a checkerboard, uncovered perceptible
texels in red, edges in cyan, boundary vertices orange, interior vertices yellow."""

from __future__ import annotations

import cv2
import numpy as np

from bunraku.mesh.coverage import PERCEPTIBLE, footprint

# The picture's longest side, px: big enough to see ~100 triangles on a small layer.
OVERLAY_SIDE = 1024
_SHIFT = 4  # sub-pixel bits for cv2 drawing


def overlay(rgba: np.ndarray, vertices_px: np.ndarray, triangles: np.ndarray,
            boundary_count: int = 0) -> np.ndarray:
    """(h, w, 4) straight-alpha layer + mesh in its texture pixels -> (H, W, 3) uint8 RGB."""
    rgba = np.asarray(rgba, np.uint8)
    verts = np.asarray(vertices_px, np.float64).reshape(-1, 2)
    s = OVERLAY_SIDE / max(rgba.shape[:2])
    if s < 1:  # shrink first, so a huge layer costs what the picture does
        h, w = rgba.shape[:2]
        size = (max(1, round(w * s)), max(1, round(h * s)))
        rgba = cv2.resize(rgba, size, interpolation=cv2.INTER_AREA)
        verts, s = verts * (size[0] / w, size[1] / h), 1.0
    h, w = rgba.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    check = np.where(((yy // 8 + xx // 8) % 2) == 0, 200, 160).astype(np.float32)
    a = rgba[:, :, 3:4].astype(np.float32) / 255
    img = rgba[:, :, :3].astype(np.float32) * a + check[..., None] * (1 - a)
    miss = (rgba[:, :, 3] >= PERCEPTIBLE) & ~footprint(verts, triangles, (h, w))
    img[miss] = (255, 0, 0)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    img = cv2.resize(np.clip(img, 0, 255).astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
    img = np.ascontiguousarray(img)
    v = np.round(verts * s * (1 << _SHIFT)).astype(np.int32)
    t = np.asarray(triangles, np.int64).reshape(-1, 3)
    if len(t):
        cv2.polylines(img, list(v[t].reshape(-1, 3, 1, 2)), True, (0, 200, 255), 1,
                      cv2.LINE_AA, _SHIFT)
    r = max(2, round(OVERLAY_SIDE / 400)) << _SHIFT
    for i, p in enumerate(v):
        colour = (255, 140, 0) if i < boundary_count else (255, 230, 0)
        cv2.circle(img, (int(p[0]), int(p[1])), r, colour, -1, cv2.LINE_AA, _SHIFT)
    return img
