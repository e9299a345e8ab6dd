"""Small geometry over arrays shared by the mesher, the transfer of motion between
meshes, the rasteriser and the Stage 2 data. Any 2-D frame (canvas pixels or the shared
[-1, 1] frame): results are in the input's units."""

from __future__ import annotations

import numpy as np


def triangle_cross(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(M,) z of (b - a) x (c - a) for each triangle (a, b, c) of ``triangles`` (M, 3)
    indexing ``points`` (N, 2): twice the signed area, positive when the corners run
    counter-clockwise in a frame with y up (clockwise on screen, y down)."""
    a, b, c = points[triangles[:, 0]], points[triangles[:, 1]], points[triangles[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def vertex_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N,) float32: a third of the summed area of each vertex's incident triangles
    (units²)."""
    out = np.zeros(len(vertices), np.float64)
    if len(triangles):
        a = 0.5 * np.abs(triangle_cross(np.asarray(vertices, np.float64), triangles))
        np.add.at(out, triangles.reshape(-1), np.repeat(a / 3.0, 3))
    return out.astype(np.float32)


def starts(counts) -> np.ndarray:
    """(n+1,) int64 boundaries of consecutive runs of ``counts`` items: run i is
    ``[starts[i], starts[i+1])``."""
    return np.concatenate([[0], np.cumsum(np.asarray(counts, np.int64))]).astype(np.int64)


def grid_triangles(nx: int, ny: int) -> np.ndarray:
    """(2 (nx-1) (ny-1), 3) int32 triangles of a grid of ``nx`` x ``ny`` vertices indexed
    row by row: each cell's two halves in turn, both counter-clockwise on screen (y down)
    and split along the same diagonal."""
    i = (np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]).ravel()
    tri = np.concatenate([np.stack([i, i + 1, i + nx], 1), np.stack([i + 1, i + nx + 1, i + nx], 1)])
    return tri.reshape(2, -1, 3).transpose(1, 0, 2).reshape(-1, 3).astype(np.int32)
