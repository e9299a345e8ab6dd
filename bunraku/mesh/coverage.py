"""How well a mesh supports its layer (paper §3.4).

Coverage is the fraction of *perceptible* texels (alpha >= 8/255) whose centre lies
inside some triangle (edges included). Works for any triangle set (generated, grid or
artist; overlapping or not). Frame: layer-texture pixels, texel (r, c) has its centre at
(c + 0.5, r + 0.5).
"""

from __future__ import annotations

import numpy as np

# Paper §3.4: "perceptible" is alpha >= 8/255 (at least 3% opacity).
PERCEPTIBLE = 8
_EPS = 1e-7


def footprint(vertices_px: np.ndarray, triangles: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) bool: texels whose centre is inside (or on) some triangle.

    Scanline rasterisation: per triangle and texel row, the x interval where the row's
    centre line is inside all three edge half-planes; intervals are summed into a
    difference array, so memory is one (h, w + 1) counter.
    """
    h, w = int(shape[0]), int(shape[1])
    v = np.asarray(vertices_px, np.float64).reshape(-1, 2)
    t = np.asarray(triangles, np.int64).reshape(-1, 3)
    out = np.zeros((h, w), bool)
    if len(t) == 0 or h == 0 or w == 0:
        return out
    rows_all, j0_all, j1_all = [], [], []
    for a, b, c in v[t]:
        area2 = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(area2) < 1e-12:
            continue
        lo = max(0, int(np.ceil(min(a[1], b[1], c[1]) - 0.5 - _EPS)))
        hi = min(h - 1, int(np.floor(max(a[1], b[1], c[1]) - 0.5 + _EPS)))
        if hi < lo:
            continue
        rows = np.arange(lo, hi + 1)
        y = rows + 0.5
        xl = np.full(len(rows), -np.inf)
        xr = np.full(len(rows), np.inf)
        ok = np.ones(len(rows), bool)
        s = np.sign(area2)
        for p, q in ((a, b), (b, c), (c, a)):
            # inside: s * cross(q - p, X - p) >= 0, linear in x: A x + B >= 0
            A = -s * (q[1] - p[1])
            B = s * ((q[0] - p[0]) * (y - p[1]) + (q[1] - p[1]) * p[0])
            scale = abs(A) + abs(q[0] - p[0]) + 1e-12
            if A > 0:
                xl = np.maximum(xl, -B / A)
            elif A < 0:
                xr = np.minimum(xr, -B / A)
            else:
                ok &= B >= -_EPS * scale
        j0 = np.ceil(xl - 0.5 - _EPS)
        j1 = np.floor(xr - 0.5 + _EPS)
        j0 = np.clip(j0, 0, w).astype(np.int64)
        j1 = np.clip(j1, -1, w - 1).astype(np.int64)
        ok &= j1 >= j0
        rows_all.append(rows[ok])
        j0_all.append(j0[ok])
        j1_all.append(j1[ok])
    if not rows_all:
        return out
    rows = np.concatenate(rows_all)
    if len(rows) == 0:
        return out
    j0 = np.concatenate(j0_all)
    j1 = np.concatenate(j1_all)
    dtype = np.int16 if len(t) < 32000 else np.int32
    diff = np.zeros((h, w + 1), dtype)
    np.add.at(diff, (rows, j0), 1)
    np.add.at(diff, (rows, j1 + 1), -1)
    np.cumsum(diff, axis=1, out=diff)
    return diff[:, :w] > 0


def coverage(alpha: np.ndarray, vertices_px: np.ndarray, triangles: np.ndarray,
             perceptible: int = PERCEPTIBLE) -> float:
    """Fraction of texels with alpha >= ``perceptible`` inside the mesh; 1.0 when the layer
    has none (nothing to miss)."""
    alpha = np.asarray(alpha)
    want = alpha >= perceptible
    n = int(np.count_nonzero(want))
    if n == 0:
        return 1.0
    fp = footprint(vertices_px, triangles, alpha.shape)
    return float(np.count_nonzero(fp & want)) / n


def mesh_stats(alpha: np.ndarray, vertices_px: np.ndarray, triangles: np.ndarray,
               perceptible: int = PERCEPTIBLE, silhouette: int = 0) -> dict:
    """Coverage and placement figures of a mesh on its layer.

    coverage: see ``coverage``. uncovered: perceptible texels outside the mesh.
    mesh_area_over_box: mesh footprint inside the alpha > ``silhouette`` bounding box,
        over that box's area (1.0 = the mesh fills the box).
    on_content: fraction of vertices on a texel with alpha > ``silhouette``.
    silhouette_iou: IoU of the footprint and the alpha > ``silhouette`` mask.
    vertices, faces: counts. (The paper scored placement at alpha > 0.)
    """
    alpha = np.asarray(alpha)
    h, w = alpha.shape
    v = np.asarray(vertices_px, np.float64).reshape(-1, 2)
    fp = footprint(v, triangles, alpha.shape)
    want = alpha >= perceptible
    n_want = int(np.count_nonzero(want))
    covered = int(np.count_nonzero(fp & want))
    sil = alpha > silhouette
    ys, xs = np.nonzero(sil.any(axis=1))[0], np.nonzero(sil.any(axis=0))[0]
    if len(ys):
        box = fp[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1]
        box_ratio = float(box.mean())
    else:
        box_ratio = 0.0
    union = int(np.count_nonzero(fp | sil))
    if len(v):
        q = np.floor(v).astype(np.int64)
        inside = (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
        on = np.zeros(len(v), bool)
        on[inside] = sil[q[inside, 1], q[inside, 0]]
        on_content = float(on.mean())
    else:
        on_content = 0.0
    return {
        "coverage": covered / n_want if n_want else 1.0,
        "uncovered": n_want - covered,
        "mesh_area_over_box": box_ratio,
        "on_content": on_content,
        "silhouette_iou": float(np.count_nonzero(fp & sil)) / union if union else 0.0,
        "vertices": int(len(v)),
        "faces": int(len(np.asarray(triangles).reshape(-1, 3))),
    }
