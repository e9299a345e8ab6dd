"""Extend an artist mesh for rendering (paper §3.4): artists mesh inside the drawn
silhouette, so their vertex set alone leaves rim texels uncovered. Keep every artist
vertex, add boundary vertices sampled from the dilated alpha > 0 contour, re-triangulate
the union; each added vertex takes its displacement from the nearest artist vertex.

Frame: layer-texture pixels (x right, y down, origin the top-left corner of the texture).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from bunraku.mesh.alpha import guard_tolerance, triangulate, unique_rows
from bunraku.mesh.contour import arc_length, hull_points, sample_closed, silhouette


def extend_artist_mesh(alpha: np.ndarray, artist_vertices_px: np.ndarray,
                       artist_triangles: np.ndarray, threshold: int = 0, dilate_px: int = 3):
    """-> (vertices_px (N + A, 2) float64, triangles (M, 3) int32, nearest_artist_index
    (N + A,) int64).

    The first N vertices are the artist's, unchanged and in order (a vertex Qhull sees as
    a duplicate of an earlier one stays in the array, unused by any triangle). Added
    vertices are sampled on each external contour of alpha > ``threshold`` dilated by
    ``dilate_px``, spaced like the artist's mesh (the median artist edge length), plus the
    contours' hull vertices those samples miss. ``nearest_artist_index[i]`` is i for
    artist vertices and the nearest artist vertex for added ones. Alpha with no content
    returns the artist mesh re-triangulated.
    """
    av = np.asarray(artist_vertices_px, np.float64).reshape(-1, 2)
    at = np.asarray(artist_triangles, np.int64).reshape(-1, 3)
    if len(av) == 0 or len(at) == 0:
        raise ValueError("extend_artist_mesh needs an artist mesh with at least one triangle")
    h, w = np.asarray(alpha).shape
    e = np.concatenate([av[at[:, 1]] - av[at[:, 0]], av[at[:, 2]] - av[at[:, 1]],
                        av[at[:, 0]] - av[at[:, 2]]])
    spacing = max(1.0, float(np.median(np.linalg.norm(e, axis=1))))
    sil = silhouette(alpha, threshold, dilate_px)
    added = np.zeros((0, 2))
    if sil is not None:
        parts = [sample_closed(c, max(3, int(round(arc_length(c) / spacing)))) for c in sil.contours]
        added = np.concatenate(parts)
        added = np.concatenate([added, hull_points(np.concatenate(sil.contours),
                                                   np.concatenate([added, av]), guard_tolerance(sil), (w, h))])
        added = unique_rows(np.clip(added, (0, 0), (w, h)))
        # An added point on top of an artist vertex would only make a sliver.
        d, _ = cKDTree(av).query(added)
        added = added[d >= 0.5]
    pts = np.concatenate([av, added])
    tri = triangulate(pts)
    nearest = np.arange(len(pts), dtype=np.int64)
    if len(added):
        nearest[len(av):] = cKDTree(av).query(added)[1]
    return pts, tri, nearest
