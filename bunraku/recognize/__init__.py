"""The layer recogniser: every layer's taxonomy subclass, side and confidence from its
pixels, combined with what its names say (``docs/recognition.md``)."""

from __future__ import annotations

import dataclasses
from functools import lru_cache

from bunraku.recognize.labels import MODES, Label, choose, recognise
from bunraku.recognize.names import name_label
from bunraku.rig.model import Rig

__all__ = ["MODES", "Label", "label_rig", "shipped"]


@lru_cache(maxsize=1)
def shipped():
    """(recogniser, segmentation network, appearance encoder): the shipped recogniser and
    the two networks whose outputs it reads (loaded once a process)."""
    from bunraku.animate.appearance import get_encoder
    from bunraku.recognize.model import ENCODER, load
    from bunraku.recognize.votes import load_segnet

    return load(), load_segnet(), get_encoder(ENCODER)


def label_rig(rig: Rig, mode: str = "auto", skip: set[str] | None = None,
              recogniser=None) -> tuple[Rig, list[Label]]:
    """The rig with every layer's ``cls`` chosen by ``mode`` (``auto``, ``names`` or
    ``pixels``: ``bunraku.recognize.labels.choose``) and ``meta["labels"]`` = {layer id:
    {"source", "confidence", "pixels"}}; ``skip``: layer ids that keep their class (static
    backgrounds); ``recogniser``: a (recogniser, segnet, encoder) triple instead of
    ``shipped()``.
    Returns the rig and the labels in layer order."""
    if mode not in MODES:
        raise ValueError(f"labels mode {mode!r}: one of {', '.join(MODES)}")
    skip = skip or set()
    names = [name_label(l, rig.canvas.width) for l in rig.layers]
    rec = None
    if mode != "names" and rig.layers:
        model, segnet, encoder = recogniser or shipped()
        rec = recognise(model, [l.texture for l in rig.layers], [l.box for l in rig.layers],
                        rig.canvas.width, rig.canvas.height, segnet, encoder)
    labels = choose(mode, names, rec)
    for i, l in enumerate(rig.layers):
        if l.id in skip:
            labels[i] = Label(l.cls, "name", 1.0)
    layers = [dataclasses.replace(l, cls=lab.subclass) for l, lab in zip(rig.layers, labels)]
    meta = dict(rig.meta)
    meta["labels"] = {
        l.id: {"source": lab.source, "confidence": round(lab.confidence, 3),
               "pixels": rec.subclass[i] if rec is not None else None}
        for i, (l, lab) in enumerate(zip(rig.layers, labels))
    }
    return dataclasses.replace(rig, layers=layers, meta=meta), labels
