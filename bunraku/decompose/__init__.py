"""Stage 1: images and layered files -> an ordered LayerStack."""

from bunraku.decompose.base import Decomposer
from bunraku.decompose.flat import decompose_image, make_decomposer
from bunraku.decompose.load import load_layer_stack
from bunraku.decompose.pngstack import write_stack
from bunraku.decompose.stack import LayerStack, StackLayer

__all__ = ["Decomposer", "LayerStack", "StackLayer", "decompose_image", "load_layer_stack",
           "make_decomposer", "write_stack"]
