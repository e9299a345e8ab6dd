"""Stage 1: images and layered files -> an ordered LayerStack.

Names are imported on first use (PEP 562), so importing one submodule does not load
the rest (``bunraku --help`` stays free of SciPy, OpenCV and OpenGL)."""

from __future__ import annotations

import importlib

_HOME = {
    "Decomposer": "bunraku.decompose.base",
    "decompose_image": "bunraku.decompose.flat",
    "make_decomposer": "bunraku.decompose.flat",
    "load_layer_stack": "bunraku.decompose.load",
    "write_stack": "bunraku.decompose.pngstack",
    "LayerStack": "bunraku.decompose.stack",
    "StackLayer": "bunraku.decompose.stack",
}
__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
