"""The trivial decomposer: the character as one layer (the paper's single-layer baseline),
behind it the static background layer from the gate."""

from __future__ import annotations

import numpy as np

from bunraku.decompose.base import Decomposer
from bunraku.decompose.crop import crop_to_alpha
from bunraku.decompose.gate import GateResult, gate
from bunraku.decompose.names import FALLBACK
from bunraku.decompose.stack import LayerStack, StackLayer
from bunraku.errors import UserError

SINGLE_CLASS = "torso/body"


def background_layer(g: GateResult) -> StackLayer | None:
    """The gate's static background as a layer (class ``names.FALLBACK``), or None."""
    if g.background is None:
        return None
    h, w = g.background.shape[:2]
    return StackLayer("background", FALLBACK, g.background, (0, 0, w, h), static=True)


def rgba_of(colour: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 colour and (H, W) float alpha in [0, 1] -> (H, W, 4) uint8."""
    a = np.round(np.clip(alpha, 0, 1) * 255).astype(np.uint8)
    return np.concatenate([colour, a[..., None]], axis=2)


class SingleLayerDecomposer(Decomposer):
    name = "single-layer"

    def decompose(self, image: np.ndarray) -> LayerStack:
        h, w = image.shape[:2]
        g = gate(image)
        layers = [l for l in [background_layer(g)] if l is not None]
        cropped = crop_to_alpha(rgba_of(g.colour, g.alpha))
        if cropped is None:
            raise UserError("image: no character found (fully transparent or one colour)")
        layers.append(StackLayer("character", SINGLE_CLASS, *cropped))
        return LayerStack(w, h, layers, source=self.name, notes=list(g.notes))
