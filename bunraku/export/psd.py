"""Export a Rig's layer stack (at rest) as a layered PSD, through psd-tools.

The document is RGBA (``docs/stack.md``, "PSD": with RGB, psd-tools turns layer alpha
into a layer mask), canvas-sized; one pixel layer per rig layer, back to front, named
after the layer, placed at its box, with its rest opacity. Layers nest in groups named
by ``Layer.part`` ('/' separates levels); a run of consecutive layers shares a group, so
document order stays draw order even where parts interleave. The result re-imports
through ``bunraku.decompose.psd.load_psd``.

Clipping masks (``Layer.masks``): a PSD clipping group clips a layer to the base beneath
it, and the base's opacity and blend mode then apply to the whole group (Photoshop's rule,
psd-tools composites the same). So a clipped layer gets Photoshop's clipping flag only
where that is Cubism's clip: one mask, not inverted, and the mask layer is the layer
directly beneath it in the same group (past layers clipped to the same base), itself
unclipped, unmasked, normal and fully opaque. Any other clipped layer (several masks,
inverted, its mask elsewhere in the stack, a mask layer translucent or at opacity 0, which
would hide the group) has its mask baked into its alpha at rest: the union
1 - Π(1 - αᵢ) of the mask layers' texture alpha at their boxes (where a layer's texture
lies at rest), or its complement, texels outside it zeroed; ``psd_notes`` says which.
``load_psd`` reads a clipping group back as its base and layers clipped to it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image
from psd_tools import PSDImage
from psd_tools.api.layers import Group, PixelLayer
from psd_tools.constants import BlendMode

from bunraku.errors import UserError
from bunraku.export.checks import canvas_size, require_boxes, require_layers, require_text
from bunraku.fsio import check_output, write_file
from bunraku.images import MAX_PIXELS
from bunraku.rig.model import Rig, rest_uncovered

#: PSD's largest document side (PSB, which goes further, is not what we write).
MAX_PSD_SIDE = 30000
#: Layer rectangles are signed 32-bit.
MAX_PSD_COORD = 2**31 - 1
#: Most canvas pixels: psd-tools composites the whole canvas when saving, about 100 B a
#: pixel (measured: 0.95 GB at 3000x3000, 1.69 GB at 4096x4096 with one small layer), so
#: this keeps an export under 1.5 GB; it is also within the pixel limit that
#: ``bunraku.decompose.psd.load_psd`` reads a PSD back with.
MAX_PSD_PIXELS = min(3072 * 4096, MAX_PIXELS)
#: psd-tools holds names in 255-character fields.
MAX_NAME = 255


#: ``Layer.blend`` as Photoshop's blend modes (Linear Dodge (Add) adds, as Cubism's additive does).
PSD_BLEND = {"normal": BlendMode.NORMAL, "additive": BlendMode.LINEAR_DODGE, "multiply": BlendMode.MULTIPLY}


def _name_ok(what: str, name: str) -> bool:
    """True when ``name`` fits the legacy (Mac Roman) name field; False when it must go
    through the Unicode name block instead; UserError when no PSD field can hold it."""
    if len(name) > MAX_NAME:
        raise UserError(f"{what}: name is {len(name)} characters; PSD names hold at most {MAX_NAME}")
    try:
        name.encode("macroman")
    except UnicodeEncodeError:
        return False
    return True


def check_rig(rig: Rig) -> tuple[int, int]:
    """The canvas size, after refusing (UserError, one line) what a PSD cannot hold, what
    bunraku could not read back and canvases above MAX_PSD_PIXELS."""
    require_layers(rig)
    require_text(rig)
    w, h = canvas_size(rig, "PSD", MAX_PSD_SIDE)
    if w * h > MAX_PSD_PIXELS:
        raise UserError(
            f"canvas: {w}x{h} = {w * h:,} pixels, above the PSD export's limit of "
            f"{MAX_PSD_PIXELS:,}"
        )
    require_boxes(rig, "PSD", MAX_PSD_COORD)
    for l in rig.layers:
        _name_ok(f"layer {l.id!r}", l.name or l.id)
        for n in l.part.split("/"):
            _name_ok(f"layer {l.id!r} part", n)
    return w, h


def _named(layer, name: str, legacy_ok: bool):
    """Give a layer created under a placeholder the name its legacy field cannot hold
    (psd-tools' setter keeps "?" there and the real name in the Unicode block)."""
    if not legacy_ok:
        layer.name = name
    return layer


def _group_path(part: str) -> list[str]:
    return [n for n in part.split("/") if n]


def clipping_flags(rig: Rig) -> list[bool]:
    """Per layer, whether Photoshop's clipping flag holds its ``masks`` exactly at rest
    (module docstring); a clipped layer without the flag is baked (``bake_masks``)."""
    index = {l.id: i for i, l in enumerate(rig.layers)}
    flags = [False] * len(rig.layers)
    for i, l in enumerate(rig.layers):
        if len(l.masks) != 1 or l.mask_inverted:
            continue
        path = _group_path(l.part)
        j = i - 1  # walk down past the layers already clipped to the same base
        while j >= 0 and flags[j] and rig.layers[j].masks == l.masks and _group_path(rig.layers[j].part) == path:
            j -= 1
        base = rig.layers[j] if j >= 0 else None
        flags[i] = (j == index[l.masks[0]] and _group_path(base.part) == path and not base.masks
                    and base.blend == "normal" and _psd_opacity(base.opacity) == 255)
    return flags


def _psd_opacity(opacity: float) -> int:
    return int(round(255 * opacity))


def bake_masks(rig: Rig, i: int) -> np.ndarray:
    """Layer ``i``'s texture with its masks applied at rest: alpha times the union
    1 - Π(1 - αᵢ) of its mask layers' alpha (its complement when inverted), every channel
    of a texel left at alpha 0 zeroed. Straight alpha, like ``Layer.texture``."""
    l = rig.layers[i]
    outside = rest_uncovered([rig.layer(m) for m in l.masks], l.box)
    keep = outside if l.mask_inverted else 1.0 - outside
    out = l.texture.copy()
    out[..., 3] = np.round(l.texture[..., 3] * keep).astype(np.uint8)
    out[out[..., 3] == 0] = 0
    return out


def psd_notes(rig: Rig, flags: list[bool] | None = None) -> list[str]:
    """The warnings a PSD export of ``rig`` has for its caller: one line naming the
    layers whose clipping masks are baked into their pixels (empty when none are)."""
    flags = clipping_flags(rig) if flags is None else flags
    baked = [l.name or l.id for l, f in zip(rig.layers, flags) if l.masks and not f]
    if not baked:
        return []
    shown = ", ".join(repr(n) for n in baked[:5]) + (f" and {len(baked) - 5} more" if len(baked) > 5 else "")
    return [f"PSD: {len(baked)} clipped layers have their masks baked into their pixels at rest "
            f"(PSD clipping holds one uninverted mask on the opaque normal layer just beneath): {shown}"]


def build_psd(rig: Rig) -> PSDImage:
    """The document; UserError for a rig a PSD cannot hold (check_rig)."""
    psd = PSDImage.new("RGBA", check_rig(rig))
    flags = clipping_flags(rig)
    open_groups: list[tuple[str, Group]] = []
    for i, l in enumerate(rig.layers):
        names = _group_path(l.part)
        keep = 0
        while keep < min(len(names), len(open_groups)) and open_groups[keep][0] == names[keep]:
            keep += 1
        del open_groups[keep:]
        for n in names[keep:]:
            parent = open_groups[-1][1] if open_groups else psd
            ok = _name_ok("part", n)
            open_groups.append((n, _named(Group.new(parent, name=n if ok else "?"), n, ok)))
        x, y, _, _ = l.box
        parent = open_groups[-1][1] if open_groups else psd
        name = l.name or l.id
        ok = _name_ok(f"layer {l.id!r}", name)
        texture = bake_masks(rig, i) if l.masks and not flags[i] else l.texture
        layer = _named(PixelLayer.frompil(Image.fromarray(texture), parent,
                                          name=name if ok else "?", top=y, left=x), name, ok)
        layer.opacity = _psd_opacity(l.opacity)
        layer.blend_mode = PSD_BLEND[l.blend]
        layer.clipping = flags[i]
    return psd


def export_psd(rig: Rig, path: str | Path, force: bool = False, notes: list[str] | None = None) -> Path:
    """Write ``path`` atomically; refuse to replace an existing file unless ``force``.
    ``notes``, when given, gets ``psd_notes(rig)`` appended (warnings for the caller)."""
    path = check_output(path, force)
    psd = build_psd(rig)
    out = write_file(path, lambda tmp: psd.save(tmp), overwrite=force)
    if notes is not None:
        notes.extend(psd_notes(rig))
    return out
