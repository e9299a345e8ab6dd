"""Layered PSD -> LayerStack (psd-tools).

Visible pixel layers in document order (back to front). Groups: a hidden group hides
its children; group opacity multiplies into its children's alpha; group names give the
part and side for children whose own names do not (see ``names``). Clipping layers are
merged into their base by psd-tools' compositor (their blend modes applied there, where
they are exact). A layer's own blend mode other than normal cannot be represented in a
rig (layers are drawn with "over"): it is composited as normal and reported in
``LayerStack.notes``; so are non-normal group modes, adjustment layers (skipped),
unrecognised names (``names.FALLBACK``) and empty layers (dropped).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from psd_tools import PSDImage
from psd_tools.constants import BlendMode, ColorMode

from bunraku.decompose.crop import crop_to_alpha
from bunraku.decompose.limits import check_size
from bunraku.decompose.names import classify
from bunraku.decompose.stack import LayerStack, StackLayer
from bunraku.errors import UserError

_GROUP_MODES_OK = (BlendMode.PASS_THROUGH, BlendMode.NORMAL)
_SKIPPED_KINDS = ("adjustment",)


def load_psd(path: str | Path) -> LayerStack:
    """Read ``path`` (.psd/.psb, RGB or grayscale) into a LayerStack; textures are
    cropped to their alpha box with a ``crop.MARGIN_PX`` margin, boxes in canvas px."""
    path = str(path)
    try:
        psd = PSDImage.open(path)
    except Exception as e:  # psd-tools raises many types for a damaged or foreign file
        raise UserError(f"{path}: not a readable PSD file ({type(e).__name__}: {e})") from None
    if psd.color_mode not in (ColorMode.RGB, ColorMode.GRAYSCALE):
        raise UserError(f"{path}: colour mode {psd.color_mode.name} is not supported; "
                        "convert the document to RGB")
    check_size(path, psd.width, psd.height)
    walker = _Walker(psd.width, psd.height)
    walker.walk(psd, [], 1.0)
    if not walker.layers:
        raise UserError(f"{path}: no visible pixel layers")
    return LayerStack(psd.width, psd.height, walker.layers, source=path, notes=walker.notes)


class _Walker:
    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self.layers: list[StackLayer] = []
        self.notes: list[str] = []
        self._merged: set[int] = set()

    def walk(self, group, groups: list[str], opacity: float) -> None:
        """``groups``: enclosing group names, nearest first; ``opacity``: their product."""
        for layer in group:  # psd-tools iterates bottom (back) to top (front)
            if not layer.visible or id(layer) in self._merged:
                continue
            where = "/".join([*reversed(groups), layer.name])
            if layer.is_group():
                if layer.blend_mode not in _GROUP_MODES_OK:
                    self.notes.append(f"group {where!r}: blend mode {layer.blend_mode.name} "
                                      "is not supported; its layers are composited as normal")
                self.walk(layer, [layer.name, *groups], opacity * layer.opacity / 255.0)
                continue
            if layer.kind in _SKIPPED_KINDS:
                self.notes.append(f"layer {where!r}: {layer.kind} layers are not supported; skipped")
                continue
            if layer.blend_mode != BlendMode.NORMAL:
                self.notes.append(f"layer {where!r}: blend mode {layer.blend_mode.name} is not "
                                  "supported; composited as normal")
            for clip in layer.clip_layers:
                self._merged.add(id(clip))
            self._add(layer, where, groups, opacity)

    def _add(self, layer, where: str, groups: list[str], opacity: float) -> None:
        x0, y0, x1, y1 = layer.bbox
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.width), min(y1, self.height)
        image = layer.composite(viewport=(x0, y0, x1, y1)) if x1 > x0 and y1 > y0 else None
        cropped = None
        if image is not None:
            rgba = np.array(image.convert("RGBA"))
            if opacity < 1.0:
                rgba[..., 3] = np.round(rgba[..., 3] * opacity).astype(np.uint8)
            cropped = crop_to_alpha(rgba, x0, y0)
        if cropped is None:
            self.notes.append(f"layer {where!r}: no visible pixels inside the canvas; dropped")
            return
        texture, box = cropped
        a = texture[..., 3].astype(np.float64)
        centre_x = box[0] + (a.sum(axis=0) * np.arange(box[2])).sum() / a.sum()
        match = classify([layer.name, *groups], centre_x, self.width)
        if not match.recognised and not match.background:
            self.notes.append(f"layer {where!r}: name not recognised; classed {match.subclass}")
        self.layers.append(StackLayer(
            name=layer.name, cls=match.subclass, texture=texture, box=box,
            static=match.background, part=groups[0] if groups else "",
        ))
