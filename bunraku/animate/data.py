"""The Stage 2 input format: characters, their (parameter, keypose) records, and the
model batches built from them. What inference builds for one rig and what training
reads from packs; NumPy only (torch is imported only inside ``collate``).

A *character* is the rest state of a rig (layer meshes in the shared frame, classes,
appearance features); a *record* is one (parameter, keypose) of it with the artist's
displacement of every vertex of every layer (frame units, zero on layers the parameter
does not move). Records come from posing the rig, so tracks with any key layout are read
the same way the runtime reads them (``bunraku.rig.pose``).

The rest state of a rig with records is its *neutral* pose (``neutral_values``: every
standard parameter at its standard default, the face and body turned to the viewer),
not the rig's own defaults: a few rigs are drawn posed (izumi's default is
``ParamAngleX`` = -30 and ``ParamBodyAngleX`` = -10, hibiki's ``ParamBodyAngleX`` = 10),
and measured from there their head turn moves one way at every key.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bunraku.geometry import vertex_areas
from bunraku.rig.model import Rig
from bunraku.rig.parameters import STANDARD, canonical_id
from bunraku.rig.pose import Poser
from bunraku.rig.taxonomy import SUBCLASS_IDS

#: A vertex moves when ‖Δv‖ exceeds 0.005 of the canvas extent (the longer canvas side
#: spans 2 frame units): the paper's gate for scoring, and the threshold below which a
#: layer counts as still.
MOVE_GATE = 0.005 * 2.0
#: Motion-prior vectors are divided by this (frame units) before they enter the model,
#: so a typical head-turn offset (~0.05) is an input of ~1.
PRIOR_SCALE = 0.05


@dataclass
class Record:
    param: str  # canonical parameter id
    q: float  # keypose value in the rig's own units
    qbar: float  # 2(q - min)/(max - min) - 1
    offsets: np.ndarray  # (V, 2) float32 frame units, all layers concatenated


@dataclass
class Character:
    """Rest geometry of one character. ``vertices`` (V, 2) frame units, all layers back
    to front concatenated; ``starts`` (L+1,) layer boundaries into it; ``cls`` (L,)
    subclass ids; ``centers`` (L, 2) layer box centres, frame units; ``area`` (V,)
    per-vertex area weight (a third of every incident triangle's area, frame units²);
    ``features`` (L, A) appearance φ; ``names`` layer names."""

    name: str
    group: str
    vertices: np.ndarray
    starts: np.ndarray
    cls: list[str]
    centers: np.ndarray
    area: np.ndarray
    features: np.ndarray
    names: list[str]
    records: list[Record] = field(default_factory=list)
    augmented: str = ""  # "" for real data, else the augmentation that made it

    @property
    def n_layers(self) -> int:
        return len(self.cls)

    def layer_of_vertex(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_layers), np.diff(self.starts))


def neutral_values(rig: Rig) -> dict[str, float]:
    """{parameter id: its neutral value in the rig's units}: the standard default
    (``STANDARD``, by canonical id) where the rig's range holds it, else the rig's own
    default (non-standard parameters, and standard ones with an unusual range)."""
    out = {}
    for p in rig.parameters:
        std = STANDARD.get(canonical_id(p.id))
        out[p.id] = float(std.default) if std is not None and p.min <= std.default <= p.max else float(p.default)
    return out


def neutral_vertices(rig: Rig) -> list[np.ndarray]:
    """Per layer, its (V, 2) vertices (shared frame) in the neutral pose."""
    return Poser(rig)(neutral_values(rig)).vertices


def rig_records(rig: Rig, params: list[str] | None = None) -> list[Record]:
    """Every keypose of every parameter (canonical id; only ``params`` if given) but the
    neutral one, with its displacement field from the neutral pose, skipping keyposes
    that move nothing. A layer hidden in the neutral pose (opacity 0: a mask, or a
    drawable a key switches on, such as a closed eye drawn apart) counts as still: what
    it does is a runtime's switch, not a motion of the art a viewer sees at rest."""
    poser = Poser(rig)
    neutral = neutral_values(rig)
    rest = poser(neutral)
    rest_v = np.concatenate(rest.vertices) if rest.vertices else np.zeros((0, 2))
    shown = np.repeat(rest.opacity > 0, [len(v) for v in rest.vertices]) if rest.vertices else np.zeros(0, bool)
    keys: dict[str, set[float]] = {}
    for t in rig.tracks:
        keys.setdefault(t.parameter, set()).update(float(k) for k in t.keys)
    out = []
    for p in rig.parameters:
        cid = canonical_id(p.id)
        if p.id not in keys or (params is not None and cid not in params) or p.max <= p.min:
            continue
        for q in sorted(keys[p.id]):
            if abs(q - neutral[p.id]) < 1e-6 or q < p.min - 1e-6 or q > p.max + 1e-6:
                continue
            off = np.concatenate(poser({**neutral, p.id: q}).vertices) - rest_v
            off[~shown] = 0.0
            if not np.any(np.abs(off) > 0):
                continue
            out.append(Record(cid, float(q), float(p.unit(q)), off.astype(np.float32)))
    return out


def character_from_rig(rig: Rig, name: str, features: np.ndarray, with_records: bool = True,
                       group: str | None = None) -> Character:
    """A Character (rest geometry, features (L, A) in layer order) from a rig. With
    records, the rest geometry is the neutral pose the records are measured from;
    without (inference), the rig's meshes as they are. ``group``: its same-character
    group (``bunraku.corpus.characters.character_group``; default: ``name``)."""
    starts = rig.vertex_starts()
    rest = neutral_vertices(rig) if with_records else [l.mesh.vertices for l in rig.layers]
    verts = np.concatenate(rest).astype(np.float32) if rig.layers else np.zeros((0, 2), np.float32)
    area = (
        np.concatenate([vertex_areas(v, l.mesh.triangles) for v, l in zip(rest, rig.layers)])
        if rig.layers
        else np.zeros(0, np.float32)
    )
    centers = np.array(
        [rig.canvas.to_frame([l.box[0] + l.box[2] / 2.0, l.box[1] + l.box[3] / 2.0]) for l in rig.layers],
        np.float32,
    ).reshape(-1, 2)
    return Character(
        name=name,
        group=name if group is None else group,
        vertices=verts,
        starts=starts,
        cls=[l.cls for l in rig.layers],
        centers=centers,
        area=area,
        features=np.asarray(features, np.float32),
        names=[l.name for l in rig.layers],
        records=rig_records(rig) if with_records else [],
    )


@dataclass
class Sample:
    """One model input: a (possibly subsampled) character at one record. Token arrays
    are (T, ...); ``layer_pos`` maps each token to its layer's position in the sample's
    layer list; ``layers`` the original layer indices kept; ``vidx`` the original vertex
    indices kept; ``amplitude`` the peak |Δv|_∞ of the token's layer over all its
    vertices; ``target`` (T, 2) artist Δv (zeros at inference)."""

    vertices: np.ndarray
    layer_pos: np.ndarray
    layers: np.ndarray
    vidx: np.ndarray
    features: np.ndarray
    param: int
    qbar: float
    target: np.ndarray
    amplitude: np.ndarray
    classes: np.ndarray  # (len(layers),) index into SUBCLASS_IDS
    prior: np.ndarray  # (len(layers), 2) prior displacement / PRIOR_SCALE (zeros without one)


def layer_amplitudes(c: Character, offsets: np.ndarray) -> np.ndarray:
    """(L,) the peak |Δv|_∞ of each layer (a_i of Eq. 12), frame units."""
    peak = np.abs(np.asarray(offsets, np.float32)).max(axis=1)
    out = np.zeros(c.n_layers, np.float32)
    nz = np.diff(c.starts) > 0
    out[nz] = np.maximum.reduceat(peak, c.starts[:-1][nz]) if peak.size else 0.0
    return out


def make_sample(
    c: Character,
    param: int,
    qbar: float,
    offsets: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    max_vertices: int | None = None,
    max_layers: int | None = None,
    max_tokens: int | None = None,
    prior: np.ndarray | None = None,
) -> Sample:
    """Build a model input. With ``rng`` and caps (training), keep at most ``max_layers``
    random layers (in stack order) and at most ``max_vertices`` random vertices of each,
    lowering the per-layer cap until the total is within ``max_tokens``. Without them
    (inference, evaluation) every vertex of every layer is a token. ``prior`` (L, 2):
    each layer's motion-prior displacement (frame units) for a model that takes one."""
    L = c.n_layers
    counts = np.diff(c.starts)
    layers = np.arange(L)
    if rng is not None and max_layers is not None and L > max_layers:
        layers = np.sort(rng.choice(L, max_layers, replace=False))
    cap = max_vertices
    if rng is not None and max_tokens is not None:
        cap = cap or int(counts.max(initial=1))
        while cap > 1 and np.minimum(counts[layers], cap).sum() > max_tokens:
            cap -= 1
    vidx, pos = [], []
    for j, li in enumerate(layers):
        idx = np.arange(c.starts[li], c.starts[li + 1])
        if rng is not None and cap is not None and len(idx) > cap:
            idx = np.sort(rng.choice(idx, cap, replace=False))
        vidx.append(idx)
        pos.append(np.full(len(idx), j, np.int64))
    vidx_a = np.concatenate(vidx) if vidx else np.zeros(0, np.int64)
    pos_a = np.concatenate(pos) if pos else np.zeros(0, np.int64)
    if offsets is None:
        target = np.zeros((len(vidx_a), 2), np.float32)
        amp = np.zeros(len(vidx_a), np.float32)
    else:
        off = np.asarray(offsets, np.float32)
        target = off[vidx_a]
        amp = layer_amplitudes(c, off)[layers][pos_a]
    return Sample(
        vertices=np.asarray(c.vertices[vidx_a], np.float32),
        layer_pos=pos_a, layers=layers, vidx=vidx_a,
        features=np.asarray(c.features[layers], np.float32),
        param=int(param), qbar=float(qbar), target=target, amplitude=amp,
        classes=np.array([_CLASS_INDEX[c.cls[li]] for li in layers], np.int64),
        prior=(np.zeros((len(layers), 2), np.float32) if prior is None
               else (np.asarray(prior, np.float32)[layers] / PRIOR_SCALE)),
    )


def collate(samples: list[Sample], device="cpu") -> dict:
    """Pad a list of samples into model tensors (see ``KeyposeTransformer.forward``)."""
    import torch

    B = len(samples)
    T = max(1, max(len(s.vertices) for s in samples))
    Lm = max(1, max(len(s.layers) for s in samples))
    A = samples[0].features.shape[1]
    v = np.zeros((B, T, 2), np.float32)
    tl = np.full((B, T), -1, np.int64)
    valid = np.zeros((B, T), bool)
    feats = np.zeros((B, Lm, A), np.float32)
    lcls = np.zeros((B, Lm), np.int64)
    lpri = np.zeros((B, Lm, 2), np.float32)
    tgt = np.zeros((B, T, 2), np.float32)
    amp = np.zeros((B, T), np.float32)
    for i, s in enumerate(samples):
        n = len(s.vertices)
        v[i, :n], tl[i, :n], valid[i, :n] = s.vertices, s.layer_pos, True
        feats[i, : len(s.layers)] = s.features
        lcls[i, : len(s.layers)] = s.classes
        lpri[i, : len(s.layers)] = s.prior
        tgt[i, :n], amp[i, :n] = s.target, s.amplitude
    t = lambda x: torch.from_numpy(x).to(device)  # noqa: E731
    return {
        "vertices": t(v), "token_layer": t(tl), "valid": t(valid),
        "n_layers": torch.tensor([len(s.layers) for s in samples], device=device),
        "layer_features": t(feats), "layer_class": t(lcls), "layer_prior": t(lpri),
        "param": torch.tensor([s.param for s in samples], device=device),
        "qbar": torch.tensor([s.qbar for s in samples], dtype=torch.float32, device=device),
        "target": t(tgt), "amplitude": t(amp),
    }


MODEL_INPUTS = ("vertices", "token_layer", "valid", "n_layers", "layer_features", "param", "qbar",
                "layer_class", "layer_prior")
_CLASS_INDEX = {c: i for i, c in enumerate(SUBCLASS_IDS)}
