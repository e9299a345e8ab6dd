"""Carry a displacement field from one mesh of a layer to another mesh of the same layer
(paper App. "Layer-to-Mesh Deployment Study": training on generated meshes with ground
truth from artist meshes closes the deployment gap).

Any frame works (pixels or shared frame) as long as both meshes and the offsets use the
same one; the output is in that frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from bunraku.geometry import triangle_cross

# Inverse-distance weighting outside the source mesh: Shepard's classic power 2 over the
# nearest few source vertices (more would blur a part's motion into its neighbours').
IDW_NEIGHBOURS = 4
IDW_POWER = 2.0
_CHUNK = 4096


def barycentric_locate(src_vertices: np.ndarray, src_triangles: np.ndarray,
                       points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point (M, 2): the lowest-numbered source triangle containing it (edges
    included; -1 when none) and its barycentric weights (M, 3). Degenerate triangles are
    skipped."""
    v = np.asarray(src_vertices, np.float64)
    t = np.asarray(src_triangles, np.int64).reshape(-1, 3)
    p = np.asarray(points, np.float64).reshape(-1, 2)
    owner = np.full(len(p), -1, np.int64)
    weights = np.zeros((len(p), 3))
    if len(t) == 0 or len(p) == 0:
        return owner, weights
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    det = triangle_cross(v, t)
    good = np.abs(det) > 1e-12 * (np.abs(b - a).sum(1) * np.abs(c - a).sum(1) + 1e-300)
    tol = 1e-9
    step = max(1, _CHUNK * 64 // max(1, len(t)))
    for s in range(0, len(p), step):
        q = p[s:s + step, None, :]
        d = q - a[None]
        l1 = (d[..., 0] * (c[:, 1] - a[:, 1]) - d[..., 1] * (c[:, 0] - a[:, 0])) / np.where(good, det, 1)
        l2 = ((b[:, 0] - a[:, 0]) * d[..., 1] - (b[:, 1] - a[:, 1]) * d[..., 0]) / np.where(good, det, 1)
        l0 = 1 - l1 - l2
        inside = good & (l0 >= -tol) & (l1 >= -tol) & (l2 >= -tol)
        hit = inside.any(axis=1)
        first = inside.argmax(axis=1)
        rows = np.nonzero(hit)[0]
        owner[s + rows] = first[rows]
        weights[s + rows] = np.stack([l0[rows, first[rows]], l1[rows, first[rows]],
                                      l2[rows, first[rows]]], axis=1)
    return owner, weights


def transfer_displacements(src_vertices: np.ndarray, src_triangles: np.ndarray,
                           src_offsets: np.ndarray, dst_vertices: np.ndarray,
                           outside: str = "idw") -> np.ndarray:
    """Offsets (K, N, 2) on a source mesh -> offsets (K, M, 2) at ``dst_vertices`` (M, 2).

    Inside the source mesh: barycentric interpolation in the containing triangle (exact
    for a field linear on each triangle; a destination vertex on a source vertex gets that
    vertex's offset). Outside: ``"idw"`` (inverse distance, power 2, nearest 4 source
    vertices; exact on a source vertex) or ``"nearest"`` (the nearest source vertex's).
    """
    sv = np.asarray(src_vertices, np.float64).reshape(-1, 2)
    off = np.asarray(src_offsets, np.float64)
    if off.ndim != 3 or off.shape[1] != len(sv) or off.shape[2] != 2:
        raise ValueError(f"src_offsets must be (K, {len(sv)}, 2), got {off.shape}")
    if outside not in ("idw", "nearest"):
        raise ValueError(f"outside must be 'idw' or 'nearest', got {outside!r}")
    dv = np.asarray(dst_vertices, np.float64).reshape(-1, 2)
    out = np.zeros((off.shape[0], len(dv), 2))
    if len(dv) == 0:
        return out
    if len(sv) == 0:
        raise ValueError("transfer_displacements needs a source mesh with vertices")
    t = np.asarray(src_triangles, np.int64).reshape(-1, 3)
    owner, wts = barycentric_locate(sv, t, dv)
    ins = owner >= 0
    if ins.any():
        corners = t[owner[ins]]  # (m, 3)
        out[:, ins] = np.einsum("mj,kmjd->kmd", wts[ins], off[:, corners])
    rest = np.nonzero(~ins)[0]
    if len(rest):
        tree = cKDTree(sv)
        if outside == "nearest":
            _, nn = tree.query(dv[rest])
            out[:, rest] = off[:, nn]
        else:
            k = min(IDW_NEIGHBOURS, len(sv))
            d, nn = tree.query(dv[rest], k=k)
            d, nn = d.reshape(len(rest), k), nn.reshape(len(rest), k)
            wgt = 1.0 / np.maximum(d, 1e-12) ** IDW_POWER
            exact = d[:, 0] < 1e-12
            wgt[exact] = 0.0
            wgt[exact, 0] = 1.0
            wgt /= wgt.sum(axis=1, keepdims=True)
            out[:, rest] = np.einsum("mj,kmjd->kmd", wgt, off[:, nn])
    return out
