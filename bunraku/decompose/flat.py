"""``decompose_image``: a flat illustration (file or array) -> LayerStack."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bunraku.decompose.base import Decomposer
from bunraku.decompose.image import as_rgba, read_image
from bunraku.decompose.stack import LayerStack
from bunraku.errors import UserError

DECOMPOSERS = ("auto", "learned", "segment", "single")


def make_decomposer(kind: str = "auto") -> Decomposer:
    """``auto``: the learned decomposer when its weights ship, else ``single``;
    ``learned``: segmentation + completion; ``segment``: segmentation without completion;
    ``single``: the character as one layer (the trivial baseline)."""
    from bunraku.decompose.learned import LearnedDecomposer, shipped_weights
    from bunraku.decompose.single import SingleLayerDecomposer

    if kind == "auto":
        kind = "learned" if shipped_weights() is not None else "single"
    if kind == "single":
        return SingleLayerDecomposer()
    if kind in ("learned", "segment"):
        return LearnedDecomposer.load(complete=kind == "learned")
    raise UserError(f"--decomposer {kind!r}: expected one of {', '.join(DECOMPOSERS)}")


def default_decomposer() -> Decomposer:
    """``make_decomposer("auto")``."""
    return make_decomposer("auto")


def decompose_image(path_or_array: str | Path | np.ndarray,
                    decomposer: Decomposer | None = None) -> LayerStack:
    """Read and check the image (``image.read_image`` / ``image.as_rgba``: one-line
    ``UserError`` for bad input), run ``decomposer`` (default: ``default_decomposer()``),
    rebuild its eyes from their pixels (``bunraku.decompose.eyes``) and return its stack
    with the reader's notes first and ``source`` set."""
    if isinstance(path_or_array, np.ndarray):
        image, notes, source = as_rgba(path_or_array), [], "array"
    else:
        image, notes = read_image(path_or_array)
        source = str(path_or_array)
    d = decomposer or default_decomposer()
    try:
        stack = d.decompose(image)
    except UserError as e:
        # Decomposers see only pixels and say "image: ..."; name the file instead.
        msg = str(e)
        raise UserError(f"{source}:{msg[6:]}" if msg.startswith("image:") else msg) from None
    from bunraku.decompose.eyes import assemble_eyes

    stack, eye_notes = assemble_eyes(stack)
    stack.notes = notes + stack.notes + eye_notes
    stack.source = f"{source} ({d.name})"
    stack.decomposed = True
    return stack
