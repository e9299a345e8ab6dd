"""A folder of PNGs <-> LayerStack.

Reading, in this order of precedence:

1. ``stack.json`` (written by ``write_stack`` / ``bunraku decompose``): canvas size and,
   per layer back to front, its file, name, class, box, static flag and (when not
   normal) blend mode.
2. ``order.txt``: one file name per line, back to front (blank lines and ``#`` comments
   ignored); ``name.png X Y`` places a PNG smaller than the canvas with its top-left
   corner at canvas pixel (X, Y).
3. Otherwise every ``*.png`` in natural file-name order (``2_x.png`` before ``10_y.png``).

Without ``stack.json`` the canvas is the union of the placed PNGs, a PNG without a
position must be canvas-sized, names come from file stems (a leading number and
separator are dropped: ``03_前髪.png`` -> ``前髪``) and classes from ``names.classify``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from bunraku.decompose.crop import crop_to_alpha
from bunraku.decompose.limits import check_size
from bunraku.decompose.names import classify
from bunraku.decompose.stack import LayerStack, StackLayer
from bunraku.errors import UserError
from bunraku.fsio import check_output, write_tree
from bunraku.images import read_rgba
from bunraku.rig.bundle import encode_png
from bunraku.rig.model import BLEND_MODES
from bunraku.rig.taxonomy import SUBCLASSES

MANIFEST = "stack.json"
ORDER = "order.txt"
FORMAT = "bunraku-stack"
VERSION = 1


def _natural_key(name: str) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def read_png_rgba(path: Path) -> np.ndarray:
    """An image file as (h, w, 4) uint8 straight alpha, through the tool's one image
    reader (its pixel limit checked from the header, before decoding); one-line
    UserError when it is not a readable image. A layer may be as small as 1x1."""
    return read_rgba(path, str(path), min_side=1)


def _member(folder: Path, name: object, where: str) -> Path:
    """``folder / name`` for a file name that stays inside ``folder`` once ``..`` and
    symlinks are resolved; UserError naming ``where`` otherwise (a stack reads only its
    own files)."""
    if not isinstance(name, str) or not name or "\0" in name:
        raise UserError(f"{where}: {name!r} is not a file name")
    p = folder / name
    root = folder.resolve()
    try:
        real = p.resolve()
    except (OSError, RuntimeError):
        raise UserError(f"{where}: {name!r} cannot be resolved (a symlink loop or a bad name)") from None
    if root not in real.parents:
        raise UserError(f"{where}: {name!r} is outside the folder {root}")
    return p


def load_png_folder(folder: str | Path) -> LayerStack:
    """Read a folder of PNG layers (see the module docstring for the rules)."""
    folder = Path(folder)
    if (folder / MANIFEST).is_file():
        return _load_manifest(folder)
    entries = _order(folder)
    images = [(name, read_png_rgba(_member(folder, name, str(folder))), pos) for name, pos in entries]
    placed = [(name, im, pos or (0, 0)) for name, im, pos in images]
    width = max(x + im.shape[1] for _, im, (x, _y) in placed)
    height = max(y + im.shape[0] for _, im, (_x, y) in placed)
    check_size(str(folder), width, height)
    for name, im, pos in images:
        if pos is None and im.shape[:2] != (height, width):
            raise UserError(
                f"{folder / name}: is {im.shape[1]}x{im.shape[0]} but the canvas is "
                f"{width}x{height}; make it canvas-sized or give its position in {ORDER} "
                f"('{name} X Y')"
            )
    layers, notes = [], []
    for name, im, (x, y) in placed:
        cropped = crop_to_alpha(im, x, y)
        if cropped is None:
            notes.append(f"{name}: fully transparent; dropped")
            continue
        texture, box = cropped
        a = texture[..., 3].astype(np.float64)
        centre_x = box[0] + (a.sum(axis=0) * np.arange(box[2])).sum() / a.sum()
        label = re.sub(r"^\d+[\s_.\-]*", "", Path(name).stem) or Path(name).stem
        match = classify([label], centre_x, width)
        if not match.recognised and not match.background:
            notes.append(f"{name}: name not recognised; classed {match.subclass}")
        layers.append(StackLayer(label, match.subclass, texture, box, static=match.background))
    if not layers:
        raise UserError(f"{folder}: every PNG is fully transparent")
    return LayerStack(width, height, layers, source=str(folder), notes=notes)


def _order(folder: Path) -> list[tuple[str, tuple[int, int] | None]]:
    order = folder / ORDER
    if not order.is_file():
        names = sorted((p.name for p in folder.glob("*.png")), key=_natural_key)
        if not names:
            raise UserError(f"{folder}: no PNG files, {ORDER} or {MANIFEST} in this folder")
        return [(n, None) for n in names]
    out = []
    try:
        text = order.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{order}: not a readable UTF-8 text file ({e})") from None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"(.+?)(?:\s+(-?\d+)\s+(-?\d+))?", line)
        name, x, y = m.group(1), m.group(2), m.group(3)
        if not _member(folder, name, f"{order}:{lineno}").is_file():
            raise UserError(f"{order}:{lineno}: {name!r} is not a file in {folder}")
        out.append((name, (int(x), int(y)) if x is not None else None))
    if not out:
        raise UserError(f"{order}: lists no files")
    return out


def _load_manifest(folder: Path) -> LayerStack:
    path = folder / MANIFEST
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") != VERSION:
            raise UserError(f"{path}: not a {FORMAT} version {VERSION} manifest")
        width, height = int(doc["width"]), int(doc["height"])
        check_size(str(path), width, height)
        layers = []
        for i, entry in enumerate(doc["layers"]):
            where = f"{path}: layers[{i}]"
            texture = read_png_rgba(_member(folder, entry["file"], f"{where}.file"))
            box = tuple(int(v) for v in entry["box"])
            if len(box) != 4 or (box[3], box[2]) != texture.shape[:2]:
                raise UserError(f"{where}.box {list(box)} disagrees with {entry['file']} "
                                f"({texture.shape[1]}x{texture.shape[0]})")
            if entry["cls"] not in SUBCLASSES:
                raise UserError(f"{where}.cls {entry['cls']!r} is not a taxonomy subclass")
            blend = entry.get("blend", "normal")
            if blend not in BLEND_MODES:
                raise UserError(f"{where}.blend {blend!r} is not one of {', '.join(BLEND_MODES)}")
            masks = entry.get("masks", [])
            if not isinstance(masks, list) or not all(type(j) is int and 0 <= j < i for j in masks):
                raise UserError(f"{where}.masks {masks!r}: must list indices of earlier layers")
            layers.append(StackLayer(str(entry["name"]), entry["cls"], texture, box,
                                     static=bool(entry.get("static", False)),
                                     part=str(entry.get("part", "")), blend=blend, masks=tuple(masks)))
    except (KeyError, TypeError, ValueError, json.JSONDecodeError, RecursionError, OSError) as e:
        detail = str(e).splitlines()[0] if str(e) else ""
        raise UserError(f"{path}: malformed manifest ({type(e).__name__}: {detail})") from None
    if not layers:
        raise UserError(f"{path}: lists no layers")
    return LayerStack(width, height, layers, source=str(doc.get("source", folder)),
                      notes=[str(n) for n in doc.get("notes", [])], decomposed=doc.get("decomposed") is True)


def write_stack(stack: LayerStack, out_dir: str | Path, force: bool = False) -> Path:
    """Write ``stack`` as ``NNNN.png`` textures (back to front) plus ``stack.json``,
    atomically (``bunraku.fsio``). Refuses an existing ``out_dir`` unless ``force``,
    and with it replaces only a previous stack. Byte-identical output for the same stack."""
    out = Path(out_dir)
    check_output(out, force, kind="stack")
    files: dict[str, bytes] = {}
    entries = []
    for i, layer in enumerate(stack.layers):
        fname = f"{i:04d}.png"
        files[fname] = encode_png(layer.texture)
        entry = {"file": fname, "name": layer.name, "cls": layer.cls,
                 "box": list(layer.box), "static": layer.static, "part": layer.part}
        if layer.blend != "normal":  # written only where it says something: older stacks stay byte-identical
            entry["blend"] = layer.blend
        if layer.masks:
            entry["masks"] = list(layer.masks)
        entries.append(entry)
    doc = {"format": FORMAT, "version": VERSION, "width": stack.width,
           "height": stack.height, "source": stack.source, "notes": stack.notes,
           "layers": entries}
    if stack.decomposed:  # written only when set: older stacks stay byte-identical
        doc["decomposed"] = True
    files[MANIFEST] = (json.dumps(doc, ensure_ascii=False, indent=1) + "\n").encode("utf-8")
    write_tree(files, out, overwrite=force, kind="stack")
    return out
