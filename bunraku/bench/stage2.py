"""Stage 2's metric: the paper's protocol (§4.3), true generation only.

Per-vertex direction cosine between predicted and artist displacement, on the vertices
the artist moves (‖Δv‖ > ``MOVE_GATE``), averaged within a (layer, parameter, keypose)
triple, then within a character; reported as mean and median over characters, with the
median magnitude ratio (mean predicted norm / mean artist norm on the same vertices,
same averaging), the number of characters whose cosine reaches 0.80, and per parameter
with its support. A zero prediction scores cosine 0.

Area-weighted cosine (density-invariant): within a triple, each moving vertex's cosine is
weighted by its area share (a third of its incident triangles' area, rest mesh, frame
units²), so the triple score approximates ∫ cos dA over the moving part of the layer
rather than an average over however many vertices the mesher put there; the hierarchy
above it is unchanged. Re-meshing a layer more densely changes the plain score (new
interior vertices each count as much as a silhouette vertex) far more than this one.

The paper's three switches: ``params`` (which parameters are scored), vocabulary mapping
by name (a rig's ids are canonicalised and looked up in the checkpoint's own vocabulary;
unmapped ones are listed, never re-indexed), ``layers`` (which layers are scored while
every layer stays in the forward pass).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bunraku.animate.data import MOVE_GATE
from bunraku.rig.taxonomy import SUBCLASSES, matches

__all__ = ["MOVE_GATE", "USABLE", "Triple", "evaluate", "format_table", "layer_selected",
           "score_record", "summarise", "ModelPredictor"]

#: A character is usable when its mean cosine reaches this.
USABLE = 0.80


@dataclass
class Triple:
    character: str
    layer: int
    param: str
    qbar: float
    cos: float
    cos_area: float
    mag: float
    moving: int


def layer_selected(cls: str, name: str, selectors: list[str] | None) -> bool:
    """A layer is scored when no selector is given, or one names its taxonomy class or
    subclass, or equals its name."""
    if not selectors:
        return True
    for s in selectors:
        if (s in SUBCLASSES or "/" not in s) and cls in SUBCLASSES and matches(cls, s):
            return True
        if s == name:
            return True
    return False


def score_record(c, r, pred: np.ndarray, layers: list[str] | None = None) -> list[Triple]:
    """Triples of one character record ``r`` given the predicted (V, 2) field."""
    gt = np.asarray(r.offsets, np.float64)
    pr = np.asarray(pred, np.float64)
    gn = np.linalg.norm(gt, axis=1)
    pn = np.linalg.norm(pr, axis=1)
    moving = gn > MOVE_GATE
    dot = (gt * pr).sum(1)
    cos = np.where(pn > 0, dot / np.maximum(gn * pn, 1e-30), 0.0)
    out = []
    for li in range(c.n_layers):
        a, b = c.starts[li], c.starts[li + 1]
        m = moving[a:b]
        if not m.any() or not layer_selected(c.cls[li], c.names[li] if c.names else "", layers):
            continue
        cs = cos[a:b][m]
        w = np.asarray(c.area[a:b], np.float64)[m]
        cos_area = float((cs * w).sum() / w.sum()) if w.sum() > 0 else float(cs.mean())
        mag = float(pn[a:b][m].mean() / gn[a:b][m].mean())
        out.append(Triple(c.name, li, r.param, r.qbar, float(cs.mean()), cos_area, mag, int(m.sum())))
    return out


def _mean(xs) -> float:
    return float(np.mean(xs)) if len(xs) else float("nan")


def summarise(triples: list[Triple], support: dict[str, int] | None = None) -> dict:
    """Character-level summary of triples (see module docstring)."""
    per_char: dict[str, list[Triple]] = {}
    for t in triples:
        per_char.setdefault(t.character, []).append(t)
    chars = sorted(per_char)
    c_cos = np.array([_mean([t.cos for t in per_char[c]]) for c in chars])
    c_area = np.array([_mean([t.cos_area for t in per_char[c]]) for c in chars])
    c_mag = np.array([_mean([t.mag for t in per_char[c]]) for c in chars])
    params = sorted({t.param for t in triples})
    per_param = {}
    for p in params:
        pc = [
            (_mean([t.cos for t in per_char[c] if t.param == p]),
             _mean([t.cos_area for t in per_char[c] if t.param == p]),
             _mean([t.mag for t in per_char[c] if t.param == p]))
            for c in chars
            if any(t.param == p for t in per_char[c])
        ]
        arr = np.array(pc).reshape(-1, 3)
        per_param[p] = {
            "cos": float(arr[:, 0].mean()), "cos_area": float(arr[:, 1].mean()),
            "mag_median": float(np.median(arr[:, 2])), "characters": len(pc),
            "support": int((support or {}).get(p, 0)),
        }
    return {
        "characters": len(chars),
        "cos_mean": _mean(c_cos), "cos_median": float(np.median(c_cos)) if len(chars) else float("nan"),
        "cos_area_mean": _mean(c_area),
        "cos_area_median": float(np.median(c_area)) if len(chars) else float("nan"),
        "mag_median": float(np.median(c_mag)) if len(chars) else float("nan"),
        "usable": int((c_cos >= USABLE).sum()),
        "per_character": {c: {"cos": float(a), "cos_area": float(b), "mag": float(m)}
                          for c, a, b, m in zip(chars, c_cos, c_area, c_mag)},
        "per_param": per_param,
        "triples": len(triples),
    }


def evaluate(predictor, characters, params: list[str] | None = None,
             layers: list[str] | None = None, progress=None) -> list[Triple]:
    """Triples of ``predictor.predict(character, record)`` over the records of
    ``characters`` (only parameters in ``params`` when given; a predictor with a
    ``vocab`` attribute scores only the parameters it names)."""
    vocab = getattr(predictor, "vocab", None)
    out = []
    for c in characters:
        for r in c.records:
            if (params and r.param not in params) or (vocab is not None and r.param not in vocab):
                continue
            out += score_record(c, r, predictor.predict(c, r), layers)
        if progress is not None:
            progress()
    return out


class ModelPredictor:
    """Adapter: a checkpoint (or bare model + vocabulary) as a predictor."""

    def __init__(self, model, vocab: list[str], bf16: bool = False, name: str = "model"):
        self.model, self.vocab, self.bf16, self.name = model, list(vocab), bf16, name

    def predict(self, c, r) -> np.ndarray:
        from bunraku.animate.infer import predict_passes

        was = self.model.training
        self.model.eval()
        try:
            return predict_passes(self.model, self.vocab, c, [(r.param, r.qbar)], bf16=self.bf16)[0]
        finally:
            self.model.train(was)


def format_table(rows: list[tuple[str, dict]]) -> str:
    """A Markdown table of summaries (one row per method)."""
    head = ("| method | cos mean | cos median | area-cos mean | area-cos median | mag median "
            "| chars >= 0.80 |\n|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {name} | {s['cos_mean']:.3f} | {s['cos_median']:.3f} | {s['cos_area_mean']:.3f} "
        f"| {s['cos_area_median']:.3f} | {s['mag_median']:.3f} | {s['usable']}/{s['characters']} |\n"
        for name, s in rows
    )
    return head + body
