"""Layered PSD -> LayerStack (psd-tools).

Visible pixel layers in document order (back to front). Groups: a hidden group hides
its children; group opacity multiplies into its children's alpha; group names give the
part and side for children whose own names do not (see ``names``). Clipping layers are
merged into their base by psd-tools' compositor (their blend modes applied there, where
they are exact). A layer's own blend mode other than normal cannot be represented in a
rig (layers are drawn with "over"): it is composited as normal and reported in
``LayerStack.notes``; so are non-normal group modes, adjustment layers (skipped),
unrecognised names (``names.FALLBACK``) and empty layers (dropped).

Depth: 8-, 16- and 32-bit documents are read; psd-tools' compositor gives 8 bits per
channel (it truncates, so a 16-bit value lands at most one level below rounding). Every
layer's channel data is decoded at the header's depth first, so a damaged file (or a
header whose depth was changed) is refused rather than composited as garbage.
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from pathlib import Path

import numpy as np
from psd_tools import PSDImage
from psd_tools.compression import PSDDecompressionWarning
from psd_tools.constants import BlendMode, ColorMode, Compression

from bunraku.decompose.crop import crop_to_alpha
from bunraku.decompose.limits import MAX_PIXELS, check_size
from bunraku.decompose.names import classify
from bunraku.decompose.stack import LayerStack, StackLayer
from bunraku.errors import UserError

_GROUP_MODES_OK = (BlendMode.PASS_THROUGH, BlendMode.NORMAL)
#: A layer's own blend modes a rig draws (``Layer.blend``): over an opaque backdrop,
#: Photoshop's Multiply and Linear Dodge (Add) are the Cubism multiply and additive.
_LAYER_BLENDS = {BlendMode.NORMAL: "normal", BlendMode.MULTIPLY: "multiply", BlendMode.LINEAR_DODGE: "additive"}
_SKIPPED_KINDS = ("adjustment",)
#: A layer may extend past the canvas, but its stored pixels are decoded whole: more
#: than this many is refused before decoding.
MAX_LAYER_PIXELS = 4 * MAX_PIXELS


@contextlib.contextmanager
def _quiet_logger(name: str):
    """Silence a library's logger for a block: its warnings ("Invalid signature", "Unknown
    key") would reach stderr through logging's last-resort handler."""
    log = logging.getLogger(name)
    level, log.level = log.level, logging.CRITICAL + 1
    try:
        yield
    finally:
        log.setLevel(level)


def load_psd(path: str | Path) -> LayerStack:
    """Read ``path`` (.psd/.psb, RGB or grayscale) into a LayerStack; textures are
    cropped to their alpha box with a ``crop.MARGIN_PX`` margin, boxes in canvas px."""
    path = str(path)
    # psd-tools and Pillow warn (and log) about what they tolerate; errors here are one
    # line, and a decode failure is caught as an error by _check_channels
    with warnings.catch_warnings(), _quiet_logger("psd_tools"):
        warnings.simplefilter("ignore")
        try:
            psd = PSDImage.open(path)
        except Exception as e:  # psd-tools raises many types for a damaged or foreign file
            raise UserError(f"{path}: not a readable PSD file ({type(e).__name__}: {_first_line(e)})") from None
        if psd.color_mode not in (ColorMode.RGB, ColorMode.GRAYSCALE):
            raise UserError(f"{path}: colour mode {psd.color_mode.name} is not supported; "
                            "convert the document to RGB")
        if psd.depth not in (8, 16, 32):
            raise UserError(f"{path}: {psd.depth} bit(s) per channel is not supported; save it with 8 or 16")
        check_size(path, psd.width, psd.height)
        walker = _Walker(psd.width, psd.height, path, psd.depth, psd.version)
        try:
            walker.walk(psd, [], 1.0)
        except UserError:
            raise
        except Exception as e:  # a layer psd-tools parsed but cannot composite
            raise UserError(f"{path}: not a readable PSD file ({type(e).__name__}: {_first_line(e)})") from None
    if not walker.layers:
        raise UserError(f"{path}: no visible pixel layers")
    return LayerStack(psd.width, psd.height, walker.layers, source=path, notes=walker.notes)


def _first_line(e: Exception) -> str:
    return str(e).splitlines()[0] if str(e) else type(e).__name__


def _check_channels(layer, where: str, depth: int, version: int) -> None:
    """Decode ``layer``'s colour and alpha channels at the header's ``depth``; UserError
    when one does not decode to exactly its size (damaged data, a patched depth) or the
    layer stores more than MAX_LAYER_PIXELS. psd-tools would fill such a channel with
    black, or composite the bytes at the wrong depth, without an error."""
    x0, y0, x1, y1 = layer.bbox
    w, h = x1 - x0, y1 - y0
    if w <= 0 or h <= 0:
        return
    check_size(where, w, h, MAX_LAYER_PIXELS)
    for info, data in zip(layer._record.channel_info, layer._channels):
        if info.id < -1 or not data.data:  # masks have their own geometry; empty = absent
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", PSDDecompressionWarning)
                data.get_data(w, h, depth, version)
            if depth > 8 and data.compression == Compression.RLE and len(data.data) >= h * 2:
                _check_rle_rows(data.data, w, h, depth, version, f"{where}: channel {info.id}")
        except (PSDDecompressionWarning, ValueError, TypeError, OSError) as e:
            raise UserError(f"{where}: channel {info.id} does not decode as {depth}-bit {w}x{h} pixels; "
                            f"the file is damaged ({_first_line(e)})") from None


def _packbits_length(row: bytes) -> int:
    """How many bytes a PackBits row decodes to (psd-tools pads or clips it silently)."""
    i, n = 0, 0
    while i < len(row):
        b = row[i]
        if b > 128:  # repeat the next byte 257 - b times
            n, i = n + 257 - b, i + 2
        elif b < 128:  # copy the next b + 1 bytes
            n, i = n + b + 1, i + b + 2
        else:  # 128: no-op
            i += 1
    return n


def _check_rle_rows(data: bytes, w: int, h: int, depth: int, version: int, where: str) -> None:
    """Refuse RLE channel data whose rows do not decode to exactly one row at ``depth``:
    psd-tools zero-pads or clips them, so 8-bit data under a header claiming 16 bits
    would come out as garbage without an error."""
    import struct

    size = 2 if version == 1 else 4
    counts = struct.unpack(f">{h}{'H' if version == 1 else 'I'}", data[: h * size])
    pos, want = h * size, w * depth // 8
    for r, c in enumerate(counts):
        got = _packbits_length(data[pos : pos + c])
        if got != want:
            raise UserError(f"{where}: row {r} holds {got} bytes where {depth}-bit pixels need {want}; "
                            "the file is damaged")
        pos += c


class _Walker:
    def __init__(self, width: int, height: int, path: str, depth: int, version: int):
        self.width, self.height = width, height
        self.path, self.depth, self.version = path, depth, version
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
            for clip in layer.clip_layers:
                self._merged.add(id(clip))
            base = self._add(layer, where, groups, opacity, self._blend(layer, where))
            # a clipping group stays apart: each clipped layer becomes its own layer,
            # clipped to the base (Layer.masks), so an iris clipped to its eye white can
            # move and hide under the lids as in a Live2D rig
            for clip in layer.clip_layers:
                cwhere = "/".join([*reversed(groups), clip.name])
                if not clip.visible:
                    continue
                if clip.is_group() or clip.kind in _SKIPPED_KINDS:
                    self.notes.append(f"layer {cwhere!r}: a clipped {clip.kind} layer is not supported; skipped")
                    continue
                if base is None:
                    self.notes.append(f"layer {cwhere!r}: clipped to a layer with no visible pixels; dropped")
                    continue
                self._add(clip, cwhere, groups, opacity * clip.opacity / 255.0, self._blend(clip, cwhere),
                          clipped_to=base)

    def _blend(self, layer, where: str) -> str:
        """``layer``'s blend as a rig draws it; a mode no rig can draw is noted, normal."""
        blend = _LAYER_BLENDS.get(layer.blend_mode)
        if blend is None:
            self.notes.append(f"layer {where!r}: blend mode {layer.blend_mode.name} is not "
                              "supported; composited as normal")
        return blend or "normal"

    def _add(self, layer, where: str, groups: list[str], opacity: float, blend: str,
             clipped_to: int | None = None) -> int | None:
        """Append ``layer`` (its own pixels: a clipping group's base without its clipped
        layers; a clipped layer ``clipped_to`` the base's index, unclipped, taking the
        base's class when its name says nothing); its index, or None when it is dropped."""
        _check_channels(layer, f"{self.path}: layer {where!r}", self.depth, self.version)
        x0, y0, x1, y1 = layer.bbox
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.width), min(y1, self.height)
        rgba = None
        if x1 > x0 and y1 > y0 and clipped_to is None:
            image = layer.composite(viewport=(x0, y0, x1, y1), layer_filter=lambda x: x is layer)
            rgba = None if image is None else np.array(image.convert("RGBA"))
        elif x1 > x0 and y1 > y0:
            # psd-tools composites a clipped layer alone as clipped to nothing: its raw
            # pixels, at its own opacity (in ``opacity``)
            image = layer.topil()
            if image is not None:
                bx, by = layer.bbox[:2]
                rgba = np.array(image.convert("RGBA"))[y0 - by:y1 - by, x0 - bx:x1 - bx]
        cropped = None
        if rgba is not None:
            if opacity < 1.0:
                rgba[..., 3] = np.round(rgba[..., 3] * opacity).astype(np.uint8)
            cropped = crop_to_alpha(rgba, x0, y0)
        if cropped is None:
            self.notes.append(f"layer {where!r}: no visible pixels inside the canvas; dropped")
            return None
        texture, box = cropped
        a = texture[..., 3].astype(np.float64)
        centre_x = box[0] + (a.sum(axis=0) * np.arange(box[2])).sum() / a.sum()
        match = classify([layer.name, *groups], centre_x, self.width)
        cls, static = match.subclass, match.background
        if clipped_to is not None and not match.recognised:
            cls, static = self.layers[clipped_to].cls, self.layers[clipped_to].static
        elif not match.recognised and not match.background:
            self.notes.append(f"layer {where!r}: name not recognised; classed {match.subclass}")
        self.layers.append(StackLayer(
            name=layer.name, cls=cls, texture=texture, box=box,
            static=static, part=groups[0] if groups else "", blend=blend,
            masks=() if clipped_to is None else (clipped_to,),
        ))
        return len(self.layers) - 1
