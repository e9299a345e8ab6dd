"""Stage 2 baselines and oracles, on the same data and the same metric as the model.

Predictors take a ``Character`` and one of its ``Record`` s and return (V, 2) float32
displacements, frame units. Learned-free baselines are fitted on the training
characters of a fold (``fit(train_characters)``); oracles read the artist's own field.

- ``ZeroMotion``: Δv = 0 (scores 0 by the metric's convention for a zero prediction).
- ``ConstantDirection``: the mean unit displacement of each (parameter, key) over the
  training characters' moving vertices, times their mean norm, applied to every vertex.
- ``ClassMean``: the mean displacement per (parameter, key, taxonomy subclass, coarse
  canvas region of the layer centre, 3 × 3 cells of the shared frame), backing off to
  (parameter, key, subclass), (parameter, key, class), then ``ConstantDirection``:
  image-blind retrieval.
- ``CharacterMeanOracle``: the character's own single mean displacement per
  (parameter, key), applied to every vertex (the issue's 0.770 reference).
- ``TranslationOracle``: each layer's own mean displacement (rigid translation).
- ``FFDOracle(n)``: an n × n Bernstein lattice over each layer's rest bounding box fitted
  by least squares to that layer's field (the paper's expressiveness ceiling).

The learned baselines are model configurations trained by the same loop:
``per_layer_config`` (Eq. 11's block-diagonal mask) and ``coordinate_mlp_config`` (no
attention: each vertex token goes straight from its embedding to the heads).
"""

from __future__ import annotations

import dataclasses
from math import comb

import numpy as np

from bunraku.animate.model import ModelConfig
from bunraku.rig.taxonomy import class_of
from bunraku.train.dataset import Character, Record

#: Moving-vertex gate of the metric (bunraku.train.eval.MOVE_GATE), repeated here to
#: keep the baselines' statistics on exactly the scored vertices.
from bunraku.train.eval import MOVE_GATE


def key_of(r: Record) -> tuple[str, float]:
    """(parameter, normalised key rounded to 0.01): the unit baselines pool over."""
    return (r.param, round(r.qbar, 2))


def region_of(center: np.ndarray) -> int:
    """Coarse canvas region (0..8, 3 × 3 over [-1, 1]²) of a layer centre."""
    ix = int(np.clip((center[0] + 1.0) / (2.0 / 3.0), 0, 2))
    iy = int(np.clip((center[1] + 1.0) / (2.0 / 3.0), 0, 2))
    return iy * 3 + ix


def per_layer_config(cfg: ModelConfig) -> ModelConfig:
    return dataclasses.replace(cfg, per_layer=True)


def coordinate_mlp_config(cfg: ModelConfig) -> ModelConfig:
    return dataclasses.replace(cfg, n_blocks=0, per_layer=False)


class ZeroMotion:
    name = "zero motion"

    def fit(self, train: list[Character]) -> "ZeroMotion":
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        return np.zeros((len(c.vertices), 2), np.float32)


def _moving(r: Record) -> np.ndarray:
    return np.linalg.norm(np.asarray(r.offsets), axis=1) > MOVE_GATE


class ConstantDirection:
    name = "constant direction per (p, key)"

    def fit(self, train: list[Character]) -> "ConstantDirection":
        acc: dict[tuple, list] = {}
        for c in train:
            for r in c.records:
                off = np.asarray(r.offsets, np.float64)
                m = _moving(r)
                if not m.any():
                    continue
                n = np.linalg.norm(off[m], axis=1)
                a = acc.setdefault(key_of(r), [np.zeros(2), 0.0, 0])
                a[0] += (off[m] / n[:, None]).sum(0)
                a[1] += n.sum()
                a[2] += int(m.sum())
        self.table = {}
        for k, (u, s, n) in acc.items():
            d = u / max(np.linalg.norm(u), 1e-12)
            self.table[k] = (d * (s / n)).astype(np.float32)
        return self

    def vector(self, r: Record) -> np.ndarray:
        return self.table.get(key_of(r), np.zeros(2, np.float32))

    def predict(self, c: Character, r: Record) -> np.ndarray:
        return np.tile(self.vector(r), (len(c.vertices), 1))


class ClassMean:
    name = "class mean (subclass x region)"

    def fit(self, train: list[Character]) -> "ClassMean":
        self.fallback = ConstantDirection().fit(train)
        acc: dict[tuple, list] = {}
        for c in train:
            lov = c.layer_of_vertex()
            for r in c.records:
                off = np.asarray(r.offsets, np.float64)
                m = _moving(r)
                k = key_of(r)
                for li in np.unique(lov[m]):
                    sel = m & (lov == li)
                    s = off[sel].sum(0)
                    cnt = int(sel.sum())
                    sub = c.cls[li]
                    for kk in ((k, sub, region_of(c.centers[li])), (k, sub), (k, class_of(sub))):
                        a = acc.setdefault(kk, [np.zeros(2), 0])
                        a[0] += s
                        a[1] += cnt
        self.table = {k: (s / n).astype(np.float32) for k, (s, n) in acc.items()}
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        k = key_of(r)
        out = np.zeros((len(c.vertices), 2), np.float32)
        for li in range(c.n_layers):
            sub = c.cls[li]
            for kk in ((k, sub, region_of(c.centers[li])), (k, sub), (k, class_of(sub))):
                if kk in self.table:
                    vec = self.table[kk]
                    break
            else:
                vec = self.fallback.vector(r)
            out[c.starts[li] : c.starts[li + 1]] = vec
        return out


class CharacterMeanOracle:
    name = "oracle: character mean per (p, key)"

    def fit(self, train: list[Character]) -> "CharacterMeanOracle":
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        off = np.asarray(r.offsets, np.float32)
        m = _moving(r)
        vec = off[m].mean(0) if m.any() else np.zeros(2, np.float32)
        return np.tile(vec, (len(c.vertices), 1))


class TranslationOracle:
    name = "oracle: rigid translation per layer"

    def fit(self, train: list[Character]) -> "TranslationOracle":
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        off = np.asarray(r.offsets, np.float32)
        out = np.zeros_like(off)
        for li in range(c.n_layers):
            a, b = c.starts[li], c.starts[li + 1]
            if b > a:
                out[a:b] = off[a:b].mean(0)
        return out


def bernstein(t: np.ndarray, n: int) -> np.ndarray:
    """(len(t), n) Bernstein basis of degree n-1 at t in [0, 1]."""
    d = n - 1
    return np.stack([comb(d, i) * t**i * (1 - t) ** (d - i) for i in range(n)], axis=1)


class FFDOracle:
    def __init__(self, n: int):
        self.n = n
        self.name = f"oracle: FFD {n}x{n} lattice"

    def fit(self, train: list[Character]) -> "FFDOracle":
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        off = np.asarray(r.offsets, np.float64)
        out = np.zeros_like(off)
        for li in range(c.n_layers):
            a, b = c.starts[li], c.starts[li + 1]
            if b <= a:
                continue
            v = np.asarray(c.vertices[a:b], np.float64)
            lo, hi = v.min(0), v.max(0)
            t = (v - lo) / np.maximum(hi - lo, 1e-9)
            bx, by = bernstein(t[:, 0], self.n), bernstein(t[:, 1], self.n)
            basis = (bx[:, :, None] * by[:, None, :]).reshape(len(v), -1)
            ctrl, *_ = np.linalg.lstsq(basis, off[a:b], rcond=None)
            out[a:b] = basis @ ctrl
        return out.astype(np.float32)


FITTED_BASELINES = (ZeroMotion, ConstantDirection, ClassMean)
ORACLES = (CharacterMeanOracle, TranslationOracle, lambda: FFDOracle(2), lambda: FFDOracle(3))
