"""The LayerStack: Stage 1's output and Stage 2's input (ordered RGBA layers, no rig yet)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class StackLayer:
    """One layer. texture: (h, w, 4) uint8 straight alpha; box: (x, y, w, h) canvas pixels
    where the texture sits; cls: a taxonomy subclass id (``bunraku.rig.taxonomy``);
    static: True for non-character content (backgrounds, props) that must not animate;
    blend: how it composites onto the layers below (``bunraku.rig.model.BLEND_MODES``);
    masks: indices of the earlier layers of the stack that clip it (a PSD clipping group's
    base), drawn only inside their coverage (``bunraku.rig.model.Layer.masks``)."""

    name: str
    cls: str
    texture: np.ndarray
    box: tuple[int, int, int, int]
    static: bool = False
    part: str = ""
    blend: str = "normal"
    masks: tuple[int, ...] = ()


@dataclass
class LayerStack:
    """Layers back to front on a ``width`` x ``height`` canvas; ``source`` says where
    they came from (a file path, a decomposer name); ``notes`` are warnings for the user
    (e.g. unsupported blend modes that were flattened); ``decomposed``: the layers were
    cut from a flat image by a decomposer, not drawn apart by an artist."""

    width: int
    height: int
    layers: list[StackLayer]
    source: str = ""
    notes: list[str] = field(default_factory=list)
    decomposed: bool = False
