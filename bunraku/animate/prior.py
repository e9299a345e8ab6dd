"""The class-mean motion prior: what the training rigs do on average to a layer of a given
taxonomy subclass in a given part of the canvas, per (parameter, keypose).

It is the ``ClassMean`` baseline's table (``bunraku.train.baselines``), kept as plain
data so that a model can take it as an input (``ModelConfig.motion_prior``: the network
then learns what a character does *differently* from the average rig, instead of
rediscovering the average from ~20 characters) and a checkpoint can carry it
(``prior.json``). Vectors are mean displacements in shared-frame units over the moving
vertices (``bunraku.animate.data.MOVE_GATE``) of the training characters, pooled per
(parameter, key rounded to 0.01, subclass, 3 × 3 canvas region of the layer centre),
backing off to (parameter, key, subclass), (parameter, key, class), then the
(parameter, key) mean direction times the mean norm.
"""

from __future__ import annotations

import json

import numpy as np

# The metric's moving-vertex gate, so the prior averages exactly the scored vertices.
from bunraku.animate.data import MOVE_GATE
from bunraku.rig.taxonomy import class_of

FORMAT = "bunraku-motion-prior"


def key(param: str, qbar: float) -> tuple[str, float]:
    """(parameter, normalised key rounded to 0.01): the unit the prior pools over."""
    return (param, round(float(qbar), 2))


def region_of(center: np.ndarray) -> int:
    """Coarse canvas region (0..8, 3 × 3 over [-1, 1]²) of a layer centre (frame units)."""
    ix = int(np.clip((center[0] + 1.0) / (2.0 / 3.0), 0, 2))
    iy = int(np.clip((center[1] + 1.0) / (2.0 / 3.0), 0, 2))
    return iy * 3 + ix


class MotionPrior:
    def __init__(self, table: dict[tuple, np.ndarray], constant: dict[tuple, np.ndarray]):
        self.table = table  # (param, q, subclass[, region]) or (param, q, class) -> (2,)
        self.constant = constant  # (param, q) -> (2,)

    @classmethod
    def fit(cls, characters, params: list[str] | None = None) -> MotionPrior:
        """Pool the records of ``characters`` (``bunraku.animate.data.Character``), only
        those of ``params`` when given (a model's vocabulary: the rest is never looked up)."""
        acc: dict[tuple, list] = {}
        const: dict[tuple, list] = {}
        for c in characters:
            lov = c.layer_of_vertex()
            for r in c.records:
                if params is not None and r.param not in params:
                    continue
                off = np.asarray(r.offsets, np.float64)
                norm = np.linalg.norm(off, axis=1)
                m = norm > MOVE_GATE
                if not m.any():
                    continue
                k = key(r.param, r.qbar)
                a = const.setdefault(k, [np.zeros(2), 0.0, 0])
                a[0] += (off[m] / norm[m, None]).sum(0)
                a[1] += norm[m].sum()
                a[2] += int(m.sum())
                for li in np.unique(lov[m]):
                    sel = m & (lov == li)
                    sub = c.cls[li]
                    for kk in ((*k, sub, region_of(c.centers[li])), (*k, sub), (*k, class_of(sub))):
                        b = acc.setdefault(kk, [np.zeros(2), 0])
                        b[0] += off[sel].sum(0)
                        b[1] += int(sel.sum())
        table = {kk: (s / n).astype(np.float32) for kk, (s, n) in acc.items()}
        constant = {
            k: (u / max(np.linalg.norm(u), 1e-12) * (s / n)).astype(np.float32)
            for k, (u, s, n) in const.items()
        }
        return cls(table, constant)

    def constant_vector(self, param: str, qbar: float) -> np.ndarray:
        return self.constant.get(key(param, qbar), np.zeros(2, np.float32))

    def layer_vectors(self, c, param: str, qbar: float) -> np.ndarray:
        """(L, 2) float32 prior displacement of each layer of ``c`` at (param, q̄)."""
        k = key(param, qbar)
        out = np.empty((c.n_layers, 2), np.float32)
        for li, sub in enumerate(c.cls):
            for kk in ((*k, sub, region_of(c.centers[li])), (*k, sub), (*k, class_of(sub))):
                if kk in self.table:
                    out[li] = self.table[kk]
                    break
            else:
                out[li] = self.constant_vector(param, qbar)
        return out

    def to_json(self) -> str:
        rows = [[list(k), [float(x) for x in v]] for k, v in sorted(self.table.items(), key=lambda kv: str(kv[0]))]
        const = [[list(k), [float(x) for x in v]] for k, v in sorted(self.constant.items())]
        return json.dumps({"format": FORMAT, "version": 1, "table": rows, "constant": const}) + "\n"

    @classmethod
    def from_json(cls, text: str) -> MotionPrior:
        d = json.loads(text)
        if d.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} file")
        return cls({tuple(k): np.array(v, np.float32) for k, v in d["table"]},
                   {tuple(k): np.array(v, np.float32) for k, v in d["constant"]})
