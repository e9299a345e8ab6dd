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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bunraku.errors import UserError
from bunraku.rig import Rig, load
from bunraku.rig.bundle import BUFFER_NAME, RIG_JSON, texture_paths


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


def _structure(doc: dict) -> dict:
    """rig.json with what an edit may change removed: texture paths, buffer offsets and
    length, and the generator string."""
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in ("byte_offset", "texture")}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    d = strip(doc)
    d.get("asset", {}).pop("generator", None)
    d.get("buffer", {}).pop("byte_length", None)
    return d


def _other_files(root: Path, textures: list[str]) -> dict[str, bytes]:
    skip = set(textures) | {RIG_JSON, BUFFER_NAME}
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*")) if p.is_file() and p.relative_to(root).as_posix() not in skip
    }


def compare_rigs(a: Rig, b: Rig, problems: list[str], report: VerifyReport) -> None:
    """Append to ``problems`` every difference outside the textures' RGB; count what was compared."""
    if (a.canvas.width, a.canvas.height) != (b.canvas.width, b.canvas.height):
        problems.append(f"canvas: {a.canvas.width}x{a.canvas.height} became {b.canvas.width}x{b.canvas.height}")
    if json.dumps(a.meta, sort_keys=True) != json.dumps(b.meta, sort_keys=True):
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

    sa = _structure(json.loads((source / RIG_JSON).read_text(encoding="utf-8")))
    sb = _structure(json.loads((edited / RIG_JSON).read_text(encoding="utf-8")))
    if sa != sb:
        keys = sorted(k for k in set(sa) | set(sb) if sa.get(k) != sb.get(k))
        problems.append(f"{RIG_JSON}: fields other than texture paths changed ({', '.join(keys)})")

    oa, ob = _other_files(source, pa), _other_files(edited, pb)
    if oa != ob:
        diff = sorted(k for k in set(oa) | set(ob) if oa.get(k) != ob.get(k))
        problems.append(f"other files differ: {diff[:5]}")

    if problems:
        shown = "; ".join(problems[:3]) + (f"; and {len(problems) - 3} more" if len(problems) > 3 else "")
        raise EditVerificationError(
            f"{edited}: edit verification against {source} failed, {len(problems)} differences: {shown}",
            problems,
        )
    return report
