"""Synthetic rigs of a chosen size for benchmarks (deterministic)."""

from __future__ import annotations

import numpy as np

from bunraku.rig import Canvas, Layer, Mesh, Parameter, Rig, Track
from bunraku.rig.parameters import STANDARD, VOCAB_24


def synthetic_rig(n_layers: int = 40, grid: int = 8, params=VOCAB_24[:8], size: int = 1024, seed: int = 0) -> Rig:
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
        g = np.linspace(0, 1, grid)
        uv = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
        idx = np.arange(grid * grid).reshape(grid, grid)
        a, b, cc, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
        tris = np.concatenate([np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)])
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
