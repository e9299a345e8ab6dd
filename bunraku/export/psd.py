"""Export a Rig's layer stack (at rest) as a layered PSD, through psd-tools.

The document is RGBA (``docs/stack.md``, "PSD": with RGB, psd-tools turns layer alpha
into a layer mask), canvas-sized; one pixel layer per rig layer, back to front, named
after the layer, placed at its box, with its rest opacity. Layers nest in groups named
by ``Layer.part`` ('/' separates levels); a run of consecutive layers shares a group, so
document order stays draw order even where parts interleave. The result re-imports
through ``bunraku.decompose.psd.load_psd``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from PIL import Image
from psd_tools import PSDImage
from psd_tools.api.layers import Group, PixelLayer

from bunraku.errors import UserError
from bunraku.fsio import check_output, write_file
from bunraku.export.checks import require_layers
from bunraku.rig.model import Rig


def build_psd(rig: Rig) -> PSDImage:
    require_layers(rig)
    psd = PSDImage.new("RGBA", (rig.canvas.width, rig.canvas.height))
    open_groups: list[tuple[str, Group]] = []
    for l in rig.layers:
        names = [n for n in l.part.split("/") if n]
        keep = 0
        while keep < min(len(names), len(open_groups)) and open_groups[keep][0] == names[keep]:
            keep += 1
        del open_groups[keep:]
        for n in names[keep:]:
            parent = open_groups[-1][1] if open_groups else psd
            open_groups.append((n, Group.new(parent, name=n)))
        x, y, _, _ = l.box
        parent = open_groups[-1][1] if open_groups else psd
        layer = PixelLayer.frompil(Image.fromarray(l.texture), parent, name=l.name or l.id,
                                   top=y, left=x)
        layer.opacity = int(round(255 * l.opacity))
    return psd


def export_psd(rig: Rig, path: str | Path, force: bool = False) -> Path:
    """Write ``path`` atomically; refuse to replace an existing file unless ``force``."""
    path = check_output(path, force)
    psd = build_psd(rig)
    return write_file(path, lambda tmp: psd.save(tmp), overwrite=force)
