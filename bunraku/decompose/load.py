"""``load_layer_stack``: any layered input (PSD, PNG folder, written stack) -> LayerStack."""

from __future__ import annotations

from pathlib import Path

from bunraku.decompose.pngstack import load_png_folder
from bunraku.decompose.psd import load_psd
from bunraku.decompose.stack import LayerStack
from bunraku.errors import UserError

PSD_SUFFIXES = (".psd", ".psb")


def is_layered_input(path: str | Path) -> bool:
    """Whether ``path`` is layered input (a PSD/PSB file or a folder)."""
    p = Path(path)
    return p.is_dir() or p.suffix.lower() in PSD_SUFFIXES


def load_layer_stack(path: str | Path) -> LayerStack:
    """A layered PSD/PSB, or a folder of PNGs (``stack.json``, ``order.txt`` or file-name
    order; see ``pngstack``), as a LayerStack back to front in canvas pixels."""
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such file or folder")
    if p.is_dir():
        return load_png_folder(p)
    if p.suffix.lower() in PSD_SUFFIXES:
        return load_psd(p)
    raise UserError(f"{p}: not layered input (expected a .psd/.psb file or a folder of PNGs)")
