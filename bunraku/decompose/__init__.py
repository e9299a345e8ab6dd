"""Stage 1: images and layered files -> an ordered LayerStack."""

from bunraku.decompose.stack import LayerStack, StackLayer

__all__ = ["LayerStack", "StackLayer"]
