"""The recogniser's classifier: small MLP ensembles over the layer descriptors of
``bunraku.recognize.features``, run in NumPy (no torch at inference), stored as one
safetensors file.

Two passes: pass 1 sees a layer's descriptors, the segmentation network's votes and its
appearance (the Stage 2 encoder's features φ of the layer's own tile, projected on the
``PHI_DIMS`` principal axes of the training layers); pass 2 adds where the layer sits
relative to the face pass 1 found and the pass-1 classes of the layers below and above
it. Each pass is an ensemble of MLPs (standardised input -> ReLU hidden layer -> logits
over ``STEMS``) whose probabilities are averaged.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bunraku.errors import UserError
from bunraku.rig.taxonomy import SUBCLASSES

#: The side-less subclasses the classifier predicts, in index order. A paired part's side
#: comes from where it sits (``bunraku.recognize.labels``), not from the classifier.
STEMS: tuple[str, ...] = tuple(dict.fromkeys(s[:-2] if s.endswith(("_l", "_r")) else s for s in SUBCLASSES))
PAIRED: frozenset[str] = frozenset(s[:-2] for s in SUBCLASSES if s.endswith("_l"))
FORMAT = "bunraku-recognizer"
WEIGHTS_FILE = "recognizer.safetensors"
#: Principal axes of φ the classifier sees (16 beat 0 and 48 held out: docs/history/recognition-log.md).
PHI_DIMS = 16
#: The appearance encoder whose φ the projection was fitted on.
ENCODER = "efficientnet-lite0"
#: The recogniser committed with the package.
DEFAULT_PATH = Path(__file__).resolve().parent / "weights" / WEIGHTS_FILE


def stem_of(subclass: str) -> str:
    """"eyes/iris_l" -> "eyes/iris"; unpaired subclasses are their own stem."""
    return subclass[:-2] if subclass.endswith(("_l", "_r")) and subclass[:-2] in PAIRED else subclass


@dataclass
class MLP:
    """Weights of one MLP: ``layers`` [(W (in, out), b (out,)), ...], ReLU between."""

    layers: list[tuple[np.ndarray, np.ndarray]]

    def logits(self, x: np.ndarray) -> np.ndarray:
        h = x
        for k, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if k < len(self.layers) - 1:
                h = np.maximum(h, 0.0)
        return h


def softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


@dataclass
class Pass:
    """One pass: input standardisation (``mean``, ``std``) and its ensemble."""

    mean: np.ndarray
    std: np.ndarray
    members: list[MLP]

    def probs(self, x: np.ndarray) -> np.ndarray:
        """(N, F) descriptors -> (N, len(STEMS)) probabilities, the members' mean."""
        if len(x) == 0:
            return np.zeros((0, len(STEMS)), np.float32)
        z = (np.asarray(x, np.float32) - self.mean) / self.std
        return np.mean([softmax(m.logits(z)) for m in self.members], axis=0).astype(np.float32)


@dataclass
class Recognizer:
    """``phi_mean`` (D,) and ``phi_basis`` (D, PHI_DIMS): the projection of φ; ``record``:
    provenance (training characters, command, configuration)."""

    first: Pass
    second: Pass
    phi_mean: np.ndarray
    phi_basis: np.ndarray
    record: dict

    def first_input(self, x: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Pass 1's input: descriptors and votes ``x`` (L, F) beside projected φ (L, D)."""
        z = (np.asarray(phi, np.float32) - self.phi_mean) @ self.phi_basis
        return np.concatenate([x, z.astype(np.float32)], axis=1)


def to_tensors(rec: Recognizer) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The flat {name: array} and string metadata a safetensors file holds."""
    out = {"phi.mean": rec.phi_mean, "phi.basis": rec.phi_basis}
    for pname, p in (("first", rec.first), ("second", rec.second)):
        out[f"{pname}.mean"], out[f"{pname}.std"] = p.mean, p.std
        for m, mlp in enumerate(p.members):
            for k, (w, b) in enumerate(mlp.layers):
                out[f"{pname}.m{m}.l{k}.w"], out[f"{pname}.m{m}.l{k}.b"] = w, b
    meta = {"format": FORMAT, "stems": json.dumps(list(STEMS)), "record": json.dumps(rec.record, sort_keys=True)}
    return {k: np.ascontiguousarray(v, np.float32) for k, v in out.items()}, meta


def _pass(t: dict[str, np.ndarray], name: str) -> Pass:
    members = []
    m = 0
    while f"{name}.m{m}.l0.w" in t:
        layers, k = [], 0
        while f"{name}.m{m}.l{k}.w" in t:
            layers.append((t[f"{name}.m{m}.l{k}.w"], t[f"{name}.m{m}.l{k}.b"]))
            k += 1
        members.append(MLP(layers))
        m += 1
    return Pass(t[f"{name}.mean"], t[f"{name}.std"], members)


def load(path: str | Path | None = None) -> Recognizer:
    """The recogniser at ``path`` (default: the shipped one); one-line UserError when the
    file is missing, not a recogniser, or for other stems than this version's."""
    from safetensors import SafetensorError, safe_open

    p = Path(path) if path is not None else DEFAULT_PATH
    if p.is_dir():
        p = p / WEIGHTS_FILE
    if not p.is_file():
        raise UserError(f"{p}: no recogniser weights here")
    try:
        with safe_open(str(p), "np") as f:
            meta = f.metadata() or {}
            t = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError) as e:
        raise UserError(f"{p}: not a readable safetensors file ({e})") from None
    if meta.get("format") != FORMAT:
        raise UserError(f"{p}: not a Bunraku recogniser (format {meta.get('format')!r})")
    if json.loads(meta.get("stems", "[]")) != list(STEMS):
        raise UserError(f"{p}: made for another list of layer classes than this version's")
    try:
        return Recognizer(_pass(t, "first"), _pass(t, "second"), t["phi.mean"], t["phi.basis"],
                          json.loads(meta.get("record", "{}")))
    except KeyError as e:
        raise UserError(f"{p}: incomplete recogniser (no {e.args[0]})") from None
