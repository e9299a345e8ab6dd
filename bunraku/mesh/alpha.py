"""The content-conforming per-layer mesh built from alpha alone (paper §3.4).

Recipe: content = alpha > 4/255; dilate 3 px; sample *all* external contours with a
per-contour budget proportional to arc length (~55% of the vertex budget on boundaries);
a jittered interior lattice restricted to content texels; unconstrained Delaunay (Qhull);
keep all faces.

Frames: ``vertices_px`` are layer-texture pixels (x right, y down, origin the top-left
corner of the texture); ``uvs`` are the same divided by the texture size; ``layer_mesh``
returns shared-frame vertices (``bunraku.rig.model``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, QhullError

from bunraku.geometry import triangle_cross
from bunraku.mesh.contour import allocate, arc_length, hull_points, sample_closed, silhouette

# Share of the vertex budget spent on the boundary (paper §3.4: "roughly 55%").
BOUNDARY_SHARE = 0.55
# Interior lattice jitter, as a fraction of the lattice step: a quarter step keeps any two
# interior samples at least half a step apart, so the jitter never makes sliver pairs.
JITTER = 0.25
# Vertex budgets a mesh may ask for. Above MAX_BUDGET the interior lattice and Delaunay
# cost grow without use (a Live2D artist mesh has a few hundred vertices a layer; the
# paper's target is 110), and a budget of 10^8 alone needs gigabytes.
MIN_BUDGET = 3
MAX_BUDGET = 4096


class EmptyLayerWarning(UserWarning):
    """A layer had no content above the threshold, so its mesh is empty."""


@dataclass
class MeshResult:
    """A generated mesh of one layer.

    vertices_px: (N, 2) float64 layer-texture pixels (x right, y down, origin top-left).
    triangles: (M, 3) int32, each counter-clockwise on screen (positive area in x-right,
        y-down pixels).
    uvs: (N, 2) float32, vertices_px / (w, h).
    boundary_count: the first ``boundary_count`` vertices lie on the dilated outline.
    """

    vertices_px: np.ndarray
    triangles: np.ndarray
    uvs: np.ndarray
    boundary_count: int = 0

    @property
    def vertex_count(self) -> int:
        return int(len(self.vertices_px))

    @property
    def face_count(self) -> int:
        return int(len(self.triangles))


def empty_result() -> MeshResult:
    return MeshResult(np.zeros((0, 2)), np.zeros((0, 3), np.int32), np.zeros((0, 2), np.float32))


def unique_rows(pts: np.ndarray) -> np.ndarray:
    """Drop exact duplicate points, keeping first occurrences in order."""
    if len(pts) == 0:
        return pts
    _, idx = np.unique(pts, axis=0, return_index=True)
    return pts[np.sort(idx)]


def triangulate(pts: np.ndarray) -> np.ndarray:
    """Unconstrained Delaunay (Qhull) of (n, 2) points -> (m, 3) int32, on-screen CCW.
    Raises QhullError on fewer than 3 points or a collinear set."""
    if len(pts) < 3:
        raise QhullError("fewer than 3 points")
    tri = Delaunay(pts).simplices.astype(np.int32)
    return orient(pts, tri)


def orient(pts: np.ndarray, tri: np.ndarray) -> np.ndarray:
    cross = triangle_cross(pts, tri)
    out = tri.copy()
    flip = cross < 0
    out[flip, 1], out[flip, 2] = tri[flip, 2], tri[flip, 1]
    return out


def compact(pts: np.ndarray, tri: np.ndarray, boundary_count: int):
    """Remove vertices no triangle uses (Qhull drops near-coincident points; dropping faces
    orphans vertices) and renumber; returns (pts, tri, new boundary count)."""
    used = np.zeros(len(pts), bool)
    used[tri.reshape(-1)] = True
    if used.all():
        return pts, tri, boundary_count
    remap = np.cumsum(used) - 1
    return pts[used], remap[tri].astype(np.int32), int(used[:boundary_count].sum())


def guard_tolerance(sil) -> float:
    """How far the sampled outline may cut inside the dilated contour's hull, texture px:
    the dilation margin less one texel, because the discrete disc reaches less far on the
    diagonal (2.8 px for 3 px) and a content texel's centre is what must stay inside."""
    return max(0.0, sil.margin_px - 1.0)


def interior_lattice(sil, n: int, rng: np.random.Generator) -> np.ndarray:
    """About ``n`` jittered lattice points on undilated content texels, texture pixels."""
    area = sil.content_area_px
    if n <= 0 or area <= 0:
        return np.zeros((0, 2))
    step = float(np.sqrt(area / n))
    hr, wr = sil.content.shape
    ox, oy = sil.origin
    x = np.arange(ox + step / 2, ox + wr * sil.scale, step)
    y = np.arange(oy + step / 2, oy + hr * sil.scale, step)
    gx, gy = np.meshgrid(x, y)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    pts += rng.uniform(-JITTER, JITTER, pts.shape) * step
    pts = pts[sil.lookup(sil.content, pts)]
    if len(pts) > n:  # the area estimate is rough on ragged shapes: keep the budget
        pts = pts[np.sort(rng.permutation(len(pts))[:n])]
    return pts


def mesh_from_alpha(alpha: np.ndarray, budget: int = 110, seed: int = 0, threshold: int = 4,
                    dilate_px: int = 3, drop_faces: bool = False, *,
                    hull_guard: bool = True) -> MeshResult:
    """Content-conforming mesh of one layer from its alpha (h, w) uint8.

    budget: target vertex count, MIN_BUDGET to MAX_BUDGET; the result has at most this
        many (fewer when the interior lattice finds fewer content texels), unless the
        boundary alone needs more (many islands, with ``hull_guard``).
    threshold: content is alpha > threshold (out of 255).
    dilate_px: dilation of the content before contour extraction, texture pixels.
    drop_faces: drop faces whose centroid is off the dilated mask (the paper's ablation;
        off by default: a face over transparent texture rasterises to nothing).
    hull_guard: also add the hull vertices of all contours that the arc-length samples
        miss by more than the dilation less a texel (by any amount on the texture's border, where
        clipped content has no margin); at most the hull's size, it keeps tiny islands
        that get no samples, pointed tips and texture corners inside the mesh. False is
        the paper's recipe verbatim.

    An empty layer gives an empty mesh and an ``EmptyLayerWarning``. Same inputs and seed
    give byte-identical arrays.
    """
    alpha = np.asarray(alpha)
    if not MIN_BUDGET <= budget <= MAX_BUDGET:
        raise ValueError(f"budget must be {MIN_BUDGET} to {MAX_BUDGET} vertices, got {budget}")
    h, w = alpha.shape[:2]
    sil = silhouette(alpha, threshold, dilate_px)
    if sil is None:
        warnings.warn(f"layer of {w}x{h} px has no alpha above {threshold}/255: empty mesh",
                      EmptyLayerWarning, stacklevel=2)
        return empty_result()
    rng = np.random.default_rng(seed)
    contours = sil.contours
    n_b = int(round(BOUNDARY_SHARE * budget))
    lengths = np.array([arc_length(c) for c in contours])
    alloc = allocate(lengths, np.array([len(c) for c in contours]), n_b)
    parts = [sample_closed(c, int(k)) for c, k in zip(contours, alloc) if k > 0]
    boundary = np.concatenate(parts) if parts else np.zeros((0, 2))
    if hull_guard or len(boundary) < 3:
        extra = hull_points(np.concatenate(contours), boundary, guard_tolerance(sil), (w, h))
        boundary = np.concatenate([boundary, extra])
    boundary = unique_rows(boundary)
    interior = interior_lattice(sil, budget - len(boundary), rng)
    pts = unique_rows(np.concatenate([boundary, interior]))
    nb = len(boundary)
    try:
        tri = triangulate(pts)
    except QhullError:
        # A point or a line (possible only without dilation): stand in the texel squares
        # of each contour's bounding box, so its texels are still covered.
        corners = []
        for c in contours:
            lo, hi = c.min(0) - 0.5, c.max(0) + 0.5
            corners += [lo, (hi[0], lo[1]), hi, (lo[0], hi[1])]
        corners = unique_rows(np.clip(corners, (0, 0), (w, h)))
        pts = unique_rows(np.concatenate([corners, pts]))
        nb = min(len(pts), len(corners) + nb)
        tri = triangulate(pts)
    if drop_faces:
        cen = pts[tri].mean(axis=1)
        tri = tri[sil.lookup(sil.dilated, cen)]
        if len(tri) == 0:
            return empty_result()
    pts, tri, nb = compact(pts, tri, nb)
    uvs = (pts / np.array([w, h], np.float64)).astype(np.float32)
    return MeshResult(np.ascontiguousarray(pts, np.float64), np.ascontiguousarray(tri, np.int32),
                      uvs, nb)


def layer_mesh(texture_rgba: np.ndarray, box, canvas, budget: int = 110, seed: int = 0):
    """The generated mesh of a layer whose texture (h, w, 4) sits at ``box`` (x, y, w, h,
    canvas pixels) on ``canvas``, as a ``bunraku.rig.Mesh`` in the shared frame."""
    from bunraku.rig.model import Mesh

    tex = np.asarray(texture_rgba)
    if tex.ndim != 3 or tex.shape[2] != 4:
        raise ValueError(f"texture must be (h, w, 4) RGBA, got shape {tex.shape}")
    th, tw = tex.shape[:2]
    bx, by, bw, bh = box
    m = mesh_from_alpha(tex[:, :, 3], budget=budget, seed=seed)
    canvas_px = m.vertices_px * (bw / tw, bh / th) + (bx, by)
    return Mesh(canvas.to_frame(canvas_px).astype(np.float32), m.triangles, m.uvs)
