"""Offline rendering (moderngl/EGL), the NumPy reference rasterizer, loops and video.

Names are imported on first use (PEP 562), so importing one submodule does not load
the rest (``bunraku --help`` stays free of SciPy, OpenCV and OpenGL)."""

from __future__ import annotations

import importlib

_HOME = {
    "Renderer": "bunraku.render.gl",
    "render": "bunraku.render.gl",
    "shader_source": "bunraku.render.gl",
    "loop_values": "bunraku.render.loop",
    "render_frames": "bunraku.render.loop",
    "write_animation": "bunraku.render.video",
    "write_png": "bunraku.render.video",
}
__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
