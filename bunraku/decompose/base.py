"""The Stage 1 interface: one flat image in, an ordered LayerStack out.

Every backend (the single-layer baseline, the learned CPU decomposer, a GPU diffusion
model later) implements ``Decomposer``; ``decompose_image`` reads and checks the input
and hands the decomposer a clean (H, W, 4) uint8 straight-alpha array."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from bunraku.decompose.stack import LayerStack


class Decomposer(ABC):
    """``name`` identifies the backend in ``LayerStack.source`` and in reports."""

    name: str = "decomposer"

    @abstractmethod
    def decompose(self, image: np.ndarray) -> LayerStack:
        """``image``: (H, W, 4) uint8, straight alpha, canvas pixels (x right, y down).
        Returns layers back to front on an H x W canvas with taxonomy classes; layers
        that are not the character carry ``static=True``. Must be deterministic."""
