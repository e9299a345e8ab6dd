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
  image-blind retrieval (``bunraku.animate.prior.MotionPrior``, which a model can also
  take as an input).
- ``CharacterMeanOracle``: the character's own single mean displacement per
  (parameter, key), applied to every vertex.
- ``TranslationOracle``: each layer's own mean displacement (rigid translation).
- ``FFDOracle(n)``: an n × n Bernstein lattice over each layer's rest bounding box fitted
  by least squares to that layer's field (the paper's expressiveness ceiling).
- ``Structural``: not fitted: the gaze, brow, breath and body-lean keyposes a made rig
  gets (``bunraku.animate.structural``), scored on those parameters only.

The learned baselines are model configurations trained by the same loop:
``per_layer_config`` (Eq. 11's block-diagonal mask) and ``coordinate_mlp_config`` (no
attention: each vertex token goes straight from its embedding to the heads).
"""

from __future__ import annotations

import dataclasses
from math import comb

import numpy as np

# MOVE_GATE: the metric's moving-vertex gate, so the oracles' statistics use exactly the
# scored vertices.
from bunraku.animate.data import MOVE_GATE, Character, Record
from bunraku.animate.model import ModelConfig
from bunraku.animate.prior import MotionPrior


def per_layer_config(cfg: ModelConfig) -> ModelConfig:
    return dataclasses.replace(cfg, per_layer=True)


def coordinate_mlp_config(cfg: ModelConfig) -> ModelConfig:
    return dataclasses.replace(cfg, n_blocks=0, per_layer=False)


class ZeroMotion:
    name = "zero motion"

    def fit(self, train: list[Character]) -> ZeroMotion:
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        return np.zeros((len(c.vertices), 2), np.float32)


def _moving(r: Record) -> np.ndarray:
    return np.linalg.norm(np.asarray(r.offsets), axis=1) > MOVE_GATE


class ConstantDirection:
    name = "constant direction per (p, key)"

    def fit(self, train: list[Character]) -> ConstantDirection:
        self.prior = MotionPrior.fit(train)
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        return np.tile(self.prior.constant_vector(r.param, r.qbar), (len(c.vertices), 1))


class ClassMean:
    name = "class mean (subclass x region)"

    def fit(self, train: list[Character]) -> ClassMean:
        self.prior = MotionPrior.fit(train)
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        return np.repeat(self.prior.layer_vectors(c, r.param, r.qbar), np.diff(c.starts), axis=0)


class CharacterMeanOracle:
    name = "oracle: character mean per (p, key)"

    def fit(self, train: list[Character]) -> CharacterMeanOracle:
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        off = np.asarray(r.offsets, np.float32)
        m = _moving(r)
        vec = off[m].mean(0) if m.any() else np.zeros(2, np.float32)
        return np.tile(vec, (len(c.vertices), 1))


class TranslationOracle:
    name = "oracle: rigid translation per layer"

    def fit(self, train: list[Character]) -> TranslationOracle:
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

    def fit(self, train: list[Character]) -> FFDOracle:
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


class Structural:
    """The keyposes ``bunraku.animate.structural`` builds from classes and rest geometry
    (gaze, brows, breath, body lean), scored on its own parameters only (``vocab``)."""

    name = "structural (built from classes)"

    def __init__(self) -> None:
        from bunraku.animate.structural import STRUCTURAL_PARAMS

        self.vocab = list(STRUCTURAL_PARAMS)

    def fit(self, train: list[Character]) -> Structural:
        return self

    def predict(self, c: Character, r: Record) -> np.ndarray:
        from bunraku.animate.structural import max_pose, offsets_at

        at_max = max_pose(r.param, c.vertices, c.starts, c.cls)
        if at_max is None:
            return np.zeros((len(c.vertices), 2), np.float32)
        return offsets_at(r.param, r.qbar, at_max).astype(np.float32)


FITTED_BASELINES = (ZeroMotion, ConstantDirection, ClassMean)
ORACLES = (CharacterMeanOracle, TranslationOracle, lambda: FFDOracle(2), lambda: FFDOracle(3))
