"""A synthetic character rig of a given size, for sizing and exactness checks of the
exporters (e.g. 60 layers, 8 parameters) without third-party art.

Layers are grid meshes on a column of boxes. The upper two thirds are "head" layers that
every head and body angle moves with a smooth, vertex-specific warp (a rotation about a
layer-specific pivot plus a sinusoidal bend), so no two vertices share an offset: the
exporter's worst case. Eye and mouth layers also follow their open parameter; the body
follows the body angles only. Deterministic for a seed.
"""

from __future__ import annotations

import numpy as np

from bunraku.rig.model import Canvas, Layer, Mesh, Parameter, Rig, Track
from bunraku.rig.parameters import STANDARD, VOCAB_8

HEAD = ("ParamAngleX", "ParamAngleY", "ParamAngleZ", "ParamBodyAngleX", "ParamBodyAngleZ")
BODY = ("ParamBodyAngleX", "ParamBodyAngleZ")


def _grid_mesh(cols: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-square grid: (N, 2) uvs in [0, 1] and (M, 3) triangles."""
    u, v = np.meshgrid(np.linspace(0, 1, cols + 1), np.linspace(0, 1, rows + 1))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    tris = []
    for r in range(rows):
        for c in range(cols):
            a = r * (cols + 1) + c
            tris += [[a, a + 1, a + cols + 1], [a + 1, a + cols + 2, a + cols + 1]]
    return uv, np.array(tris, np.int32)


def synthetic_character(n_layers: int = 60, grid: tuple[int, int] = (12, 12),
                        params: tuple[str, ...] = VOCAB_8, seed: int = 0,
                        canvas: tuple[int, int] = (1024, 1536), texture: int = 96) -> Rig:
    """A rig with ``n_layers`` layers of (grid+1)^2 vertices each, driven by ``params``."""
    rng = np.random.default_rng(seed)
    cv = Canvas(*canvas)
    uv, tris = _grid_mesh(*grid)
    parameters = [Parameter(p, STANDARD[p].min, STANDARD[p].default, STANDARD[p].max) for p in params]
    layers, tracks = [], []
    n_head = (2 * n_layers) // 3
    for i in range(n_layers):
        w, h = int(rng.integers(texture // 2, texture)), int(rng.integers(texture // 2, texture))
        head = i < n_head
        cy = (0.15 + 0.4 * rng.random()) if head else (0.55 + 0.35 * rng.random())
        x = int((0.2 + 0.6 * rng.random()) * cv.width - w / 2)
        y = int(cy * cv.height - h / 2)
        tex = np.zeros((h, w, 4), np.uint8)
        tex[..., :3] = rng.integers(40, 220, 3)
        tex[2:-2, 2:-2, 3] = 255
        px = np.array([x, y]) + uv * [w, h]
        lid = f"layer_{i:03d}"
        layers.append(Layer(lid, lid, "face/skin" if head else "torso/garment", tex, (x, y, w, h),
                            Mesh(cv.to_frame(px), tris, uv)))
        moved = [p for p in (HEAD if head else BODY) if p in params]
        if head and i % 5 == 1:
            moved += [p for p in ("ParamEyeLOpen", "ParamEyeROpen") if p in params][:1]
        if head and i % 7 == 3 and "ParamMouthOpenY" in params:
            moved.append("ParamMouthOpenY")
        pivot = px.mean(0) + rng.normal(0, 40, 2)
        for pid in moved:
            p = STANDARD[pid]
            keys = np.array(sorted({p.min, p.default, p.max}), np.float32)
            offs = []
            for k in keys:
                s = (k - p.default) / (p.max - p.min)
                ang = 0.3 * s * rng.uniform(0.5, 1.0)
                rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
                moved_px = (px - pivot) @ rot.T + pivot
                moved_px[:, 1] += 20 * s * np.sin(px[:, 0] / 37.0)
                offs.append(cv.to_frame(moved_px) - cv.to_frame(px))
            tracks.append(Track(lid, pid, keys, np.array(offs, np.float32)))
    return Rig(cv, layers, parameters, tracks, meta={"source": "bunraku.export.synthetic", "seed": seed})
