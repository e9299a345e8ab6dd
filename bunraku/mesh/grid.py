"""The quad-grid baseline: a uniform grid over the layer's content box, each quad split
into two triangles (the paper's comparison mesh and its earlier training packs' support).

Frame: layer-texture pixels (x right, y down, origin the top-left corner of the texture).
"""

from __future__ import annotations

import math
import warnings

import cv2
import numpy as np

from bunraku.geometry import grid_triangles
from bunraku.mesh.alpha import EmptyLayerWarning, MeshResult, compact, empty_result
from bunraku.mesh.contour import content_mask, silhouette


def grid_shape(n_vertices: int, width: float, height: float) -> tuple[int, int]:
    """(nx, ny) columns and rows of grid vertices, nx * ny close to ``n_vertices``, cells
    as square as the box allows, at least 2 x 2."""
    nx = max(2, int(round(math.sqrt(n_vertices * width / height))))
    ny = max(2, int(round(n_vertices / nx)))
    return nx, ny


def grid_mesh(alpha: np.ndarray, n_vertices: int, threshold: int = 4, dilate_px: int = 3,
              drop_faces: bool = False) -> MeshResult:
    """A uniform grid of about ``n_vertices`` over the bounding box (texel corners) of
    alpha > ``threshold``. ``drop_faces`` drops triangles whose centroid is off the mask
    dilated by ``dilate_px`` (the same rule as ``mesh_from_alpha``'s ablation) and then
    unused vertices. An empty layer gives an empty mesh and an ``EmptyLayerWarning``."""
    alpha = np.asarray(alpha)
    h, w = alpha.shape
    x0, y0, bw, bh = cv2.boundingRect(content_mask(alpha, threshold))
    if bw == 0:
        warnings.warn(f"layer of {w}x{h} px has no alpha above {threshold}/255: empty mesh",
                      EmptyLayerWarning, stacklevel=2)
        return empty_result()
    nx, ny = grid_shape(n_vertices, bw, bh)
    gx, gy = np.meshgrid(np.linspace(x0, x0 + bw, nx), np.linspace(y0, y0 + bh, ny))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    tri = grid_triangles(nx, ny)
    if drop_faces:
        sil = silhouette(alpha, threshold, dilate_px)
        tri = tri[sil.lookup(sil.dilated, pts[tri].mean(axis=1))]
        if len(tri) == 0:
            return empty_result()
    pts, tri, _ = compact(pts, tri, 0)
    uvs = (pts / np.array([w, h], np.float64)).astype(np.float32)
    return MeshResult(pts, tri, uvs, 0)
