"""Synthetic rigs for tests and benchmarks: grid-meshed layers with known tracks,
deterministic for a seed, no third-party art. Every rig here is valid
(``bunraku.rig.model.validate``)."""

from __future__ import annotations

import numpy as np

from bunraku.geometry import grid_triangles
from bunraku.rig.model import Canvas, Layer, Mesh, Parameter, Rig, Track
from bunraku.rig.parameters import STANDARD, VOCAB_8, VOCAB_24

#: Parameters that move the "head" and the "body" layers of ``synthetic_character``.
HEAD = ("ParamAngleX", "ParamAngleY", "ParamAngleZ", "ParamBodyAngleX", "ParamBodyAngleZ")
BODY = ("ParamBodyAngleX", "ParamBodyAngleZ")


def grid_mesh(cols: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """A unit-square grid of ``cols`` x ``rows`` cells: (N, 2) float64 uvs in [0, 1] (row
    by row) and (M, 3) int32 triangles."""
    u, v = np.meshgrid(np.linspace(0, 1, cols + 1), np.linspace(0, 1, rows + 1))
    return np.stack([u.ravel(), v.ravel()], 1), grid_triangles(cols + 1, rows + 1)


def synthetic_character(n_layers: int = 60, grid: tuple[int, int] = (12, 12),
                        params: tuple[str, ...] = VOCAB_8, seed: int = 0,
                        canvas: tuple[int, int] = (1024, 1536), texture: int = 96) -> Rig:
    """A character-like rig for sizing and exactness checks of the exporters (e.g. 60
    layers, 8 parameters): ``n_layers`` layers of (grid+1)^2 vertices each on a column
    of boxes, driven by ``params``. The upper two thirds are "head" layers that every
    head and body angle moves with a smooth, vertex-specific warp (a rotation about a
    layer-specific pivot plus a sinusoidal bend), so no two vertices share an offset:
    the exporter's worst case. Eye and mouth layers also follow their open parameter;
    the body follows the body angles only."""
    rng = np.random.default_rng(seed)
    cv = Canvas(*canvas)
    uv, tris = grid_mesh(*grid)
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
    return Rig(cv, layers, parameters, tracks, meta={"source": "bunraku.testing", "seed": seed})


def disc_rig(n_layers: int = 40, grid: int = 8, params=VOCAB_24[:8], size: int = 1024, seed: int = 0) -> Rig:
    """``n_layers`` soft-edged disc layers, each a ``grid`` x ``grid`` quad mesh
    (2 * (grid - 1)^2 triangles; grid 8 -> 98), every layer moved by every parameter."""
    rng = np.random.default_rng(seed)
    c = Canvas(size, size)
    layers, tracks = [], []
    for i in range(n_layers):
        w = h = int(rng.integers(size // 8, size // 3))
        x, y = (int(v) for v in rng.integers(0, size - w, 2))
        yy, xx = np.mgrid[:h, :w] + 0.5
        r = np.hypot((xx - w / 2) / w, (yy - h / 2) / h)
        tex = np.zeros((h, w, 4), np.uint8)
        tex[..., :3] = rng.integers(0, 256, 3)
        tex[..., 3] = (np.clip((0.48 - r) / 0.04, 0, 1) * 255).astype(np.uint8)
        uv, tris = grid_mesh(grid - 1, grid - 1)
        verts = c.to_frame(uv * [w, h] + [x, y])
        layers.append(Layer(f"L{i}", f"L{i}", "torso/garment", tex, (x, y, w, h), Mesh(verts, tris, uv)))
        for pid in params:
            p = STANDARD[pid]
            keys = sorted({p.min, p.default, p.max})
            offs = rng.normal(0, 0.01, (len(keys), grid * grid, 2))
            offs[keys.index(p.default)] = 0
            tracks.append(Track(f"L{i}", pid, keys, offs))
    ps = [Parameter(pid, STANDARD[pid].min, STANDARD[pid].default, STANDARD[pid].max) for pid in params]
    return Rig(c, layers, ps, tracks)


def pose_paths_rig() -> Rig:
    """4 layers exercising every pose.py path: shared and separate key lists, a
    single-key track, opacity and draw-order tracks."""
    rng = np.random.default_rng(7)
    cv = Canvas(320, 240)
    uv, tris = grid_mesh(4, 4)
    layers = []
    for i in range(4):
        w, h = 60 + 10 * i, 50 + 8 * i
        x, y = 40 + 50 * i, 30 + 30 * i
        tex = np.zeros((h, w, 4), np.uint8)
        tex[..., :3] = rng.integers(0, 256, 3)
        yy, xx = np.mgrid[:h, :w]
        tex[..., 3] = np.where(np.hypot(xx - w / 2, yy - h / 2) < min(w, h) / 2.2, 220, 0)
        layers.append(Layer(f"L{i}", f"layer {i}", "torso/garment", tex, (x, y, w, h),
                            Mesh(cv.to_frame(uv * [w, h] + [x, y]), tris, uv), opacity=1.0 - 0.1 * i))
    params = [Parameter("P1", -1, 0, 1), Parameter("P2", 0, 0, 1), Parameter("P3", -30, 0, 30)]

    def offs(k):
        return rng.normal(0, 0.02, (k, 25, 2))

    tracks = [
        Track("L0", "P1", [-1, 0, 1], offs(3)),
        Track("L1", "P1", [-1, 0, 1], offs(3)),
        Track("L1", "P2", [0, 0.5, 1], offs(3), opacity=[0.9, 0.5, 0.0]),
        Track("L2", "P2", [0, 0.5, 1], offs(3), draw_order=[2, 2.5, 3.5]),
        Track("L3", "P3", [10.0], offs(1)),
        Track("L3", "P1", [-1, 1], offs(2), draw_order=[0.5, 3]),
        Track("L0", "P3", [-30, -5, 7.5, 30], offs(4), opacity=[1, 0.2, 0.6, 1]),
    ]
    return Rig(cv, layers, params, tracks, {"name": "synthetic"})
