"""Layer labels from pixels, and how they combine with labels from names.

``recognise`` runs the two passes of the classifier over an ordered stack and assigns
sides from where each paired part sits: eyes, brows, ears and side locks against the
face's centre, arms, hands and legs against the character's axis (the character's left
is on the viewer's right, the Live2D convention of ``bunraku.rig.taxonomy``).

``choose`` combines them with the labels names give (``--labels auto|names|pixels``):
``auto`` keeps a name's label where the name parses and takes the pixels' elsewhere —
unless the names as a whole are not to be trusted (names shuffled, a template's names
left on other art): when the pixels find the names no more likely on the layers that
carry them than on the stack's other layers (``names_trusted``), every layer takes the
pixels' label. One name the pixels doubt is kept: on held-out characters the pixels are
wrong more often than a parsed name is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bunraku.recognize.features import context_features, face_features, overlaps, stack_features
from bunraku.recognize.model import PAIRED, STEMS, Recognizer, stem_of
from bunraku.recognize.votes import segnet_votes

#: auto: a stack's names are trusted when the pixels' mean log-probability of each
#: parsed layer's named part beats that of the same names dealt at random by at least
#: this (nats). Measured held out with the recogniser before φ: true names scored 1.26
#: and up, shuffled ones at most 0.93; with the shipped one every shuffled stack of the
#: corpus fails the test and no named one does (docs/recognition.md).
TRUST_MARGIN = 1.1
#: Below this many parsed names, or this few distinct parts among them, the names carry
#: too little to test that way; they are then untrusted only when the pixels give most of
#: them (``UNTRUSTED``) less than ``CONTRADICT``.
MIN_PARSED = 4
MIN_PARTS = 3
CONTRADICT = 0.05
UNTRUSTED = 0.5
#: Paired parts whose side is read against the face's centre (the rest: the body's axis).
_FACE_SIDED = frozenset({"eyes/white", "eyes/iris", "eyes/lash", "eyes/brow", "face/ear", "hair/side"})
MODES = ("auto", "names", "pixels")


@dataclass
class Recognition:
    """Per layer: ``probs`` (L, len(STEMS)); ``subclass`` with its side; ``confidence``
    (the top stem's probability); ``face`` the face box (x0, y0, x1, y1, character
    frame: see ``bunraku.recognize.features``) or None."""

    probs: np.ndarray
    subclass: list[str]
    confidence: np.ndarray
    face: tuple[float, float, float, float] | None


def face_box(base: np.ndarray, probs: np.ndarray) -> tuple[float, float, float, float] | None:
    """The face: the box (character frame) of the layer most likely face skin, weighted by
    its size; None when no layer is at least 0.2 likely face skin."""
    if len(base) == 0:
        return None
    p = probs[:, STEMS.index("face/skin")]
    score = p * np.sqrt(np.exp(base[:, 8]))
    i = int(np.argmax(score))
    if p[i] < 0.2:
        return None
    return float(base[i, 2]), float(base[i, 4]), float(base[i, 3]), float(base[i, 5])


def sided(stem: str, cx: float, face: tuple | None) -> str:
    """The subclass of ``stem`` for a layer whose centre is ``cx`` (character frame)."""
    if stem not in PAIRED:
        return stem
    ref = (face[0] + face[2]) / 2.0 if face is not None and stem in _FACE_SIDED else 0.0
    return f"{stem}_{'l' if cx >= ref else 'r'}"


def describe(textures: list[np.ndarray], boxes: list[tuple[int, int, int, int]], width: int, height: int,
             segnet, encoder) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the recogniser reads of an ordered stack (back to front; straight RGBA uint8
    ``textures`` at canvas-pixel ``boxes`` on a ``width`` x ``height`` canvas): (L,
    N_BASE + N_VOTES) float32, the pixel descriptors and the segmentation network's
    votes (``segnet``: as ``bunraku.recognize.votes.load_segnet`` gives, or None); the
    stack's (L, L) ``overlaps``; and (L, D) φ, the appearance ``encoder``'s features of
    each layer (``bunraku.animate.appearance``)."""
    from bunraku.animate.appearance import layer_tile

    d = stack_features(textures, boxes, width, height)
    # no FeatureCache: a cache that lives for one call would only hash every texture
    phi = np.zeros((0, encoder.dim), np.float32)
    if textures:
        phi = encoder.encode(np.stack([layer_tile(t) for t in textures]))
    return np.concatenate([d.base, segnet_votes(segnet, d)], axis=1), overlaps(d.rasters), phi


def second_input(x: np.ndarray, cover: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, tuple | None]:
    """The second pass's input: the first's ``x``, the layer relative to the face that the
    first pass's probabilities ``p1`` point to, and what lies below and above it (as
    ``p1`` sees them). Returns it and the face box."""
    face = face_box(x, p1)
    return np.concatenate([x, face_features(x, face), context_features(cover, p1)], axis=1), face


def recognise(model: Recognizer, textures: list[np.ndarray], boxes: list[tuple[int, int, int, int]],
              width: int, height: int, segnet, encoder) -> Recognition:
    """Labels for an ordered stack (back to front): straight RGBA uint8 ``textures`` at
    canvas-pixel ``boxes`` on a ``width`` x ``height`` canvas."""
    return recognise_described(model, *describe(textures, boxes, width, height, segnet, encoder))


def recognise_described(model: Recognizer, x: np.ndarray, cover: np.ndarray, phi: np.ndarray) -> Recognition:
    """Labels from what ``describe`` gives."""
    x1 = model.first_input(x, phi)
    x2, face = second_input(x1, cover, model.first.probs(x1))
    p2 = model.second.probs(x2)
    top = p2.argmax(axis=1) if len(p2) else np.zeros(0, int)
    subs = [sided(STEMS[k], float(x[i, 0]), face) for i, k in enumerate(top)]
    return Recognition(p2, subs, p2.max(axis=1) if len(p2) else np.zeros(0, np.float32), face)


@dataclass
class Label:
    """One layer's label: ``subclass``, ``source`` ("name", "pixels" or "both": they
    agree), ``confidence`` (the pixels' probability of the chosen part; 1.0 for a name
    the pixels were not asked about)."""

    subclass: str
    source: str
    confidence: float


def names_trusted(name_labels: list[str | None], rec: Recognition) -> bool:
    """Whether the stack's parsed names agree with its pixels well enough to be used:
    the pixels' mean log-probability of the parts the names give, on the layers that
    carry them, against the mean over every (layer, name) pairing of the same names
    (what a random dealing of those names would score)."""
    parsed = [(i, STEMS.index(stem_of(nl))) for i, nl in enumerate(name_labels) if nl is not None]
    if len(parsed) < MIN_PARSED:
        return True
    idx = np.array([i for i, _ in parsed])
    lab = np.array([k for _, k in parsed])
    p = rec.probs[idx]
    if len(set(lab.tolist())) < MIN_PARTS:
        return float((p[np.arange(len(lab)), lab] < CONTRADICT).mean()) <= UNTRUSTED
    logp = np.log(np.maximum(p, 1e-4))
    return float(logp[np.arange(len(lab)), lab].mean() - logp[:, lab].mean()) >= TRUST_MARGIN


def choose(mode: str, name_labels: list[str | None], rec: Recognition | None) -> list[Label]:
    """Per layer, the label ``mode`` picks from ``name_labels`` (a subclass where the
    layer's names parse, else None) and the recognition ``rec`` (needed unless mode is
    "names"). In "names" mode a layer whose name does not parse keeps None's stand-in,
    ``torso/accessory``."""
    if mode == "names" or rec is None:
        return [Label(nl or "torso/accessory", "name", 1.0) for nl in name_labels]
    trusted = mode == "auto" and names_trusted(name_labels, rec)
    out = []
    for i, nl in enumerate(name_labels):
        ps, pconf = rec.subclass[i], float(rec.confidence[i])
        if mode == "auto" and nl is not None and stem_of(nl) == stem_of(ps):
            out.append(Label(nl if trusted else ps, "both", pconf))
        elif nl is not None and trusted:
            out.append(Label(nl, "name", float(rec.probs[i, STEMS.index(stem_of(nl))])))
        else:
            out.append(Label(ps, "pixels", pconf))
    return out
