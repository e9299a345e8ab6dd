"""Offline rendering (moderngl/EGL), the NumPy reference rasterizer, loops and video."""

from bunraku.render.gl import Renderer, render, shader_source
from bunraku.render.loop import loop_values, render_frames
from bunraku.render.video import write_animation, write_png

__all__ = ["Renderer", "loop_values", "render", "render_frames", "shader_source", "write_animation", "write_png"]
