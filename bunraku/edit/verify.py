"""The mechanical check that a texture edit left the rig itself untouched (paper §4.6).

Between a source bundle and its edited copy, byte for byte: every layer's vertex
positions, triangle list and UVs; every track's keys, every displacement frame (one
(N, 2) offset array per key, frame units), opacities and draw orders; the parameters,
the canvas, the layers' ids, names, classes, parts, boxes and opacities, and ``meta``.
Every texture keeps its pixel size and its alpha channel exactly; a layer outside the
edit keeps its PNG file byte for byte; files other than the textures, ``rig.json`` and
``rig.bin`` are unchanged. In ``rig.json`` only texture paths (and the buffer layout and
the writer's name) may differ.
"""

from __future__ import annotations

import json
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from bunraku.errors import UserError
from bunraku.rig import Rig, load
from bunraku.rig.bundle import BUFFER_NAME, RIG_JSON, BundleError, texture_paths

# rig.json keys an edit may change wherever they occur (texture paths, buffer offsets).
_EDITABLE_KEYS = frozenset({"byte_offset", "texture"})


class EditVerificationError(UserError):
    """The edited bundle differs from its source in something other than textures;
    ``problems`` lists every difference found."""

    def __init__(self, message: str, problems: list[str]):
        super().__init__(message)
        self.problems = problems


@dataclass
class VerifyReport:
    """What was compared (all equal, or verify_edit would have raised)."""

    layers: int = 0
    vertices: int = 0
    triangles: int = 0
    frames: int = 0
    tracks: int = 0
    parameters: int = 0
    changed: list[str] = field(default_factory=list)  # ids of layers whose texture changed

    def summary(self) -> str:
        return (
            f"verified: {self.layers} layers, {self.vertices} vertices, {self.triangles} triangles, "
            f"{self.frames} displacement frames ({self.tracks} tracks), {self.parameters} parameters "
            f"byte-identical; {len(self.changed)} textures changed, each with its size and alpha kept"
        )


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def same_tree(a, b, same_leaf=lambda x, y: x == y, skip: frozenset[str] = frozenset()) -> bool:
    """Whether two parsed-JSON trees are equal, dict keys in ``skip`` ignored at every
    depth and leaves compared with ``same_leaf``. Iterative, so any nesting depth the
    JSON parser accepted compares without recursion."""
    stack = [(a, b)]
    while stack:
        x, y = stack.pop()
        if isinstance(x, dict) and isinstance(y, dict):
            keys = x.keys() - skip
            if keys != y.keys() - skip:
                return False
            stack.extend((x[k], y[k]) for k in keys)
        elif isinstance(x, list) and isinstance(y, list):
            if len(x) != len(y):
                return False
            stack.extend(zip(x, y))
        elif isinstance(x, (dict, list)) or isinstance(y, (dict, list)) or not same_leaf(x, y):
            return False
    return True


def _same_json_text(x, y) -> bool:
    """Leaves equal as JSON text: 1 and 1.0, or 1 and true, differ."""
    return json.dumps(x) == json.dumps(y)


def _structure(doc: dict) -> dict:
    """rig.json's top level with what an edit may change there removed: the generator
    string and the buffer's length (texture paths and offsets are skipped by the
    comparison, :data:`_EDITABLE_KEYS`)."""
    d = dict(doc)
    for key, drop in (("asset", "generator"), ("buffer", "byte_length")):
        if isinstance(d.get(key), dict):
            d[key] = {k: v for k, v in d[key].items() if k != drop}
    return d


def _structure_changes(a: dict, b: dict) -> list[str]:
    """Top-level keys of two rig.json documents that differ in more than an edit may change."""
    sa, sb = _structure(a), _structure(b)
    return sorted(k for k in (sa.keys() | sb.keys()) - _EDITABLE_KEYS
                  if k not in sa or k not in sb or not same_tree(sa[k], sb[k], skip=_EDITABLE_KEYS))


def regular_file(root: Path, rel: str, what: str) -> Path:
    """``root/rel`` when every component below ``root`` is a real folder and the last a
    regular file: no symbolic link anywhere, so nothing outside the bundle is read through
    it. Raises BundleError otherwise (``what`` names the field)."""
    cur = root
    parts = PurePosixPath(rel).parts
    for i, name in enumerate(parts):
        cur = cur / name
        try:
            mode = os.lstat(cur).st_mode
        except OSError:
            raise BundleError(cur, f"{what}: {rel!r} is missing") from None
        if stat.S_ISLNK(mode):
            raise BundleError(cur, f"{what}: {rel!r} goes through a symbolic link; edit copies only "
                                   f"regular files inside the bundle")
        if not (stat.S_ISREG(mode) if i == len(parts) - 1 else stat.S_ISDIR(mode)):
            raise BundleError(cur, f"{what}: {rel!r} is not a regular file")
    return cur


def plain_files(root: Path) -> list[str]:
    """Bundle-relative paths (sorted, POSIX) of the regular files under ``root``, found
    without following symbolic links: a link, and anything under a linked folder, is not
    part of the bundle's own files (nor are FIFOs and devices)."""
    out = []
    for top, dirs, files in os.walk(root, followlinks=False):
        dirs.sort()
        for name in files:
            f = Path(top) / name
            if stat.S_ISREG(os.lstat(f).st_mode):
                out.append(f.relative_to(root).as_posix())
    return sorted(out)


def _other_files(root: Path, textures: list[str]) -> list[str]:
    skip = set(textures) | {RIG_JSON, BUFFER_NAME}
    return [rel for rel in plain_files(root) if rel not in skip]


def compare_rigs(a: Rig, b: Rig, problems: list[str], report: VerifyReport) -> None:
    """Append to ``problems`` every difference outside the textures' RGB; count what was compared."""
    if (a.canvas.width, a.canvas.height) != (b.canvas.width, b.canvas.height):
        problems.append(f"canvas: {a.canvas.width}x{a.canvas.height} became {b.canvas.width}x{b.canvas.height}")
    if not same_tree(a.meta, b.meta, _same_json_text):
        problems.append("meta: changed")
    if len(a.parameters) != len(b.parameters):
        problems.append(f"parameters: {len(a.parameters)} became {len(b.parameters)}")
    for pa, pb in zip(a.parameters, b.parameters):
        if (pa.id, pa.name) != (pb.id, pb.name) or not _same(
            np.array([pa.min, pa.default, pa.max], np.float64), np.array([pb.min, pb.default, pb.max], np.float64)
        ):
            problems.append(f"parameter {pa.id!r}: changed")
    report.parameters = len(a.parameters)
    if len(a.layers) != len(b.layers):
        problems.append(f"layers: {len(a.layers)} became {len(b.layers)}")
    for i, (la, lb) in enumerate(zip(a.layers, b.layers)):
        where = f"layers[{i}] ({la.id!r})"
        for name in ("id", "name", "cls", "part", "box", "opacity"):
            if getattr(la, name) != getattr(lb, name):
                problems.append(f"{where}.{name}: {getattr(la, name)!r} became {getattr(lb, name)!r}")
        for name in ("vertices", "triangles", "uvs"):
            if not _same(getattr(la.mesh, name), getattr(lb.mesh, name)):
                problems.append(f"{where}.mesh.{name}: not byte-identical")
        if la.texture.shape != lb.texture.shape:
            problems.append(f"{where}.texture: size {la.texture.shape[1]}x{la.texture.shape[0]} "
                            f"became {lb.texture.shape[1]}x{lb.texture.shape[0]}")
        elif not _same(la.texture[..., 3], lb.texture[..., 3]):
            n = int(np.count_nonzero(la.texture[..., 3] != lb.texture[..., 3]))
            problems.append(f"{where}.texture: alpha differs in {n} pixels")
        elif not _same(la.texture, lb.texture):
            report.changed.append(la.id)
        report.vertices += la.mesh.vertex_count
        report.triangles += la.mesh.triangle_count
    report.layers = len(a.layers)
    if len(a.tracks) != len(b.tracks):
        problems.append(f"tracks: {len(a.tracks)} became {len(b.tracks)}")
    for i, (ta, tb) in enumerate(zip(a.tracks, b.tracks)):
        where = f"tracks[{i}] ({ta.layer!r}, {ta.parameter!r})"
        if (ta.layer, ta.parameter) != (tb.layer, tb.parameter):
            problems.append(f"{where}: became ({tb.layer!r}, {tb.parameter!r})")
        for name in ("keys", "opacity", "draw_order"):
            if not _same(getattr(ta, name), getattr(tb, name)):
                problems.append(f"{where}.{name}: not byte-identical")
        if ta.offsets.shape != tb.offsets.shape:
            problems.append(f"{where}.offsets: shape {ta.offsets.shape} became {tb.offsets.shape}")
        else:
            bad = [k for k in range(ta.offsets.shape[0]) if ta.offsets[k].tobytes() != tb.offsets[k].tobytes()]
            if bad:
                problems.append(f"{where}.offsets: displacement frames {bad} not byte-identical")
        report.frames += int(ta.keys.size)
    report.tracks = len(a.tracks)


def verify_edit(source: Path | str, edited: Path | str, edited_layers: set[str] | None = None,
                source_rig: Rig | None = None) -> VerifyReport:
    """Check bundle ``edited`` against bundle ``source``; raise EditVerificationError naming
    every difference (first ones first) unless only textures' RGB and paths changed.

    ``edited_layers``: ids of the layers the edit was allowed to touch; any other layer
    must keep its texture file byte for byte. ``None`` allows every layer.
    ``source_rig``: ``source`` already loaded (saves reading it again)."""
    source, edited = Path(source), Path(edited)
    a = source_rig if source_rig is not None else load(source)
    b = load(edited)
    pa, pb = texture_paths(source), texture_paths(edited)
    problems: list[str] = []
    report = VerifyReport()
    compare_rigs(a, b, problems, report)

    for i, la in enumerate(a.layers):
        if i >= len(pb) or edited_layers is None or la.id in edited_layers:
            continue
        if pa[i] != pb[i]:
            problems.append(f"layers[{i}] ({la.id!r}): not edited, but its texture path became {pb[i]!r}")
        elif (source / pa[i]).read_bytes() != (edited / pb[i]).read_bytes():
            problems.append(f"layers[{i}] ({la.id!r}): not edited, but its texture file changed")
    if edited_layers is not None:
        stray = [lid for lid in report.changed if lid not in edited_layers]
        if stray:
            problems.append(f"textures of layers outside the edit changed: {stray}")

    keys = _structure_changes(json.loads((source / RIG_JSON).read_text(encoding="utf-8")),
                              json.loads((edited / RIG_JSON).read_text(encoding="utf-8")))
    if keys:
        problems.append(f"{RIG_JSON}: fields other than texture paths changed ({', '.join(keys)})")

    stray = sorted(_other_files(edited, pb))
    if stray:
        problems.append(f"files rig.json does not name: {stray[:5]}")

    if problems:
        shown = "; ".join(problems[:3]) + (f"; and {len(problems) - 3} more" if len(problems) > 3 else "")
        raise EditVerificationError(
            f"{edited}: edit verification against {source} failed, {len(problems)} differences: {shown}",
            problems,
        )
    return report
