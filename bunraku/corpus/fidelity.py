"""How closely an imported rig reproduces its source runtime.

All errors are Euclidean vertex distances in *source canvas pixels*, over the layers'
drawables where the source defines them. The source composite is drawn from the atlases
by :mod:`bunraku.corpus.raster` in source draw order, with live clipping masks, opacities
and the Cubism blend equations, at the rig's canvas size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bunraku.corpus.convert import HIDDEN_OPACITY, is_hit_area
from bunraku.corpus.raster import Atlas, warp
from bunraku.corpus.source import SourceModel, load_atlas
from bunraku.render.textures import composite
from bunraku.rig.model import Rig
from bunraku.rig.pose import Poser


@dataclass
class ErrorStats:
    max: float
    mean: float  # mean over posed vertices of all states
    states: int

    def as_dict(self) -> dict:
        return {"max_px": self.max, "mean_px": self.mean, "states": self.states}


class Checker:
    """Poses a rig and its source at the same values and measures the difference."""

    def __init__(self, source: SourceModel, rig: Rig):
        self.source, self.rig = source, rig
        self.poser = Poser(rig)
        src = rig.meta["source"]
        self.src_of_layer = list(src["drawable_index"])
        self.ids = dict(src["parameter_ids"])  # rig id -> source id
        Ws, Hs = source.canvas
        self.S = max(Ws, Hs) / 2.0
        self.centre = np.array([Ws / 2.0, Hs / 2.0])

    def errors(self, values: dict[str, float]) -> np.ndarray:
        """Per-vertex errors (source px) at rig parameter values, concatenated."""
        st = self.source.state({self.ids[k]: v for k, v in values.items()})
        pz = self.poser(values)
        out = []
        for li, si in enumerate(self.src_of_layer):
            v = st.vertices[si]
            if v is None:
                continue
            mine = pz.vertices[li] * self.S + self.centre
            out.append(np.linalg.norm(mine - v, axis=1))
        return np.concatenate(out) if out else np.zeros(0)

    def _stats(self, value_sets: list[dict[str, float]]) -> ErrorStats:
        errs = [self.errors(v) for v in value_sets]
        allv = np.concatenate(errs) if errs else np.zeros(0)
        return ErrorStats(float(allv.max()) if allv.size else 0.0, float(allv.mean()) if allv.size else 0.0, len(errs))

    def key_sets(self) -> list[dict[str, float]]:
        """Every key of every parameter, the others at default."""
        out = []
        for p in self.rig.parameters:
            keys = sorted({float(k) for t in self.rig.tracks_of(p.id) for k in t.keys})
            out += [{p.id: k} for k in keys]
        return out

    def between_sets(self) -> list[dict[str, float]]:
        """Midpoints between consecutive keys of each parameter, the others at default."""
        out = []
        for p in self.rig.parameters:
            keys = sorted({float(k) for t in self.rig.tracks_of(p.id) for k in t.keys})
            out += [{p.id: (a + b) / 2.0} for a, b in zip(keys[:-1], keys[1:])]
        return out

    def combo_sets(self, n: int = 24, seed: int = 0) -> list[dict[str, float]]:
        """``n`` random states of 2 or 3 parameters at uniform values in their ranges."""
        rng = np.random.default_rng(seed)
        ps = self.rig.parameters
        out = []
        if len(ps) < 2:
            return out
        for _ in range(n):
            k = int(rng.integers(2, min(3, len(ps)) + 1))
            pick = rng.choice(len(ps), size=k, replace=False)
            out.append({ps[i].id: float(rng.uniform(ps[i].min, ps[i].max)) for i in pick})
        return out

    def keys(self) -> ErrorStats:
        return self._stats(self.key_sets())

    def between(self) -> ErrorStats:
        return self._stats(self.between_sets())

    def combos(self, n: int = 24, seed: int = 0) -> ErrorStats:
        return self._stats(self.combo_sets(n, seed))


def source_composite(source: SourceModel, size: tuple[int, int], values: dict[str, float] | None = None) -> np.ndarray:
    """(H, W, 4) float32 premultiplied composite of the source at ``values`` (source ids),
    drawn at ``size`` = (W, H) pixels (the source canvas scaled to it)."""
    Ws, Hs = source.canvas
    W, H = size
    S, centre = max(Ws, Hs) / 2.0, np.array([Ws / 2.0, Hs / 2.0])
    s_rig, c_rig = max(W, H) / 2.0, np.array([W / 2.0, H / 2.0])
    st = source.state(values)
    atlases: dict[int, Atlas] = {}

    def atlas(k):
        if k not in atlases:
            atlases[k] = Atlas(load_atlas(source.textures[k]))
        return atlases[k]

    def px(v):
        return (v - centre) / S * s_rig + c_rig

    out = np.zeros((H, W, 4), np.float32)
    box = (0, 0, W, H)
    for i in np.argsort(st.ranks()):
        d = source.drawables[i]
        v = st.vertices[i]
        if v is None or not st.visible[i] or st.opacity[i] <= HIDDEN_OPACITY or d.triangles.size == 0:
            continue
        if is_hit_area(d.id, source.hit_areas) or not (0 <= d.texture < len(source.textures)):
            continue
        img = warp(atlas(d.texture), d.uvs, d.triangles, px(v), box)
        if d.masks:
            cover = np.zeros((H, W), np.float32)
            for m in d.masks:
                mv = st.vertices[m]
                md = source.drawables[m]
                if mv is None or not (0 <= md.texture < len(source.textures)):
                    continue
                a = warp(atlas(md.texture), md.uvs, md.triangles, px(mv), box)[..., 3]
                cover = cover + a - cover * a
            img *= (1.0 - cover if d.inverted_mask else cover)[..., None]
        img *= np.float32(st.opacity[i])
        composite(out, img, d.blend)
    return out


def over_white(prem: np.ndarray) -> np.ndarray:
    """Premultiplied RGBA in [0, 1] -> RGB over white."""
    return prem[..., :3] + (1.0 - prem[..., 3:4])
