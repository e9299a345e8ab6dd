"""Export a Rig's layer stack (at rest) as a layered PSD, through psd-tools.

The document is RGBA (``docs/stack.md``, "PSD": with RGB, psd-tools turns layer alpha
into a layer mask), canvas-sized; one pixel layer per rig layer, back to front, named
after the layer, placed at its box, with its rest opacity. Layers nest in groups named
by ``Layer.part`` ('/' separates levels); a run of consecutive layers shares a group, so
document order stays draw order even where parts interleave. The result re-imports
through ``bunraku.decompose.psd.load_psd``.
"""

from __future__ import annotations

from pathlib import Path

from PIL import Image
from psd_tools import PSDImage
from psd_tools.api.layers import Group, PixelLayer
from psd_tools.constants import BlendMode

from bunraku.errors import UserError
from bunraku.export.checks import canvas_size, require_boxes, require_layers, require_text
from bunraku.fsio import check_output, write_file
from bunraku.images import MAX_PIXELS
from bunraku.rig.model import Rig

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


def build_psd(rig: Rig) -> PSDImage:
    """The document; UserError for a rig a PSD cannot hold (check_rig)."""
    psd = PSDImage.new("RGBA", check_rig(rig))
    open_groups: list[tuple[str, Group]] = []
    for l in rig.layers:
        names = [n for n in l.part.split("/") if n]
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
        layer = _named(PixelLayer.frompil(Image.fromarray(l.texture), parent,
                                          name=name if ok else "?", top=y, left=x), name, ok)
        layer.opacity = int(round(255 * l.opacity))
        layer.blend_mode = PSD_BLEND[l.blend]
    return psd


def export_psd(rig: Rig, path: str | Path, force: bool = False) -> Path:
    """Write ``path`` atomically; refuse to replace an existing file unless ``force``."""
    path = check_output(path, force)
    psd = build_psd(rig)
    return write_file(path, lambda tmp: psd.save(tmp), overwrite=force)
