"""Bunraku: one character illustration or layered PSD -> an editable, drivable Live2D rig."""

__version__ = "0.1.0"
