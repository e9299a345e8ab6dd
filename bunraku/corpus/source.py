"""What a source Live2D model looks like to the importer, whatever its format.

A :class:`SourceModel` is a loaded Cubism 2 or Cubism 3+ model that can be put in any
parameter state and read back exactly (:meth:`SourceModel.state`). Frames:

* vertices: *source canvas pixels*, x right, y down, origin at the top-left corner of
  the model's own canvas (``SourceModel.canvas``);
* UVs: into the drawable's atlas image, u right, v down, (0, 0) = top-left corner.

Readers live in :mod:`bunraku.corpus.cubism2` and :mod:`bunraku.corpus.cubism3`;
:func:`bunraku.corpus.load_source` picks one by file name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from bunraku.errors import UserError


class SourceError(UserError):
    """A model that cannot be imported; ``str()`` names the file and the problem."""


@dataclass
class SourceParameter:
    id: str  # as the model spells it (Cubism 2 ids are not mapped here)
    min: float
    default: float
    max: float
    name: str = ""
    keys: np.ndarray = field(default_factory=lambda: np.zeros(0))  # keyform values, sorted


@dataclass
class SourcePart:
    id: str
    name: str = ""
    parent: str = ""  # "" for a root part


@dataclass
class SourceDrawable:
    """Static facts of one art mesh. ``index`` is its position in the source's lists."""

    index: int
    id: str
    texture: int
    uvs: np.ndarray  # (N, 2) float64, atlas image space, v down
    triangles: np.ndarray  # (M, 3) int32
    part: str
    masks: list[int] = field(default_factory=list)  # source indices of clipping drawables
    inverted_mask: bool = False
    blend: str = "normal"  # normal | additive | multiply


@dataclass
class State:
    """The model at one set of parameter values, per drawable in source order.

    vertices: (N, 2) float64 source canvas pixels, or None where the runtime leaves the
        mesh undefined (Cubism 2 meshes outside their keyform range).
    opacity: (D,) final opacity in [0, 1] (keyform x deformer x part opacity).
    order: (D,) the runtime's draw-order value; drawing sorts by (order, index).
    visible: (D,) bool, drawn at all (defined, not culled by the runtime).
    """

    vertices: list[np.ndarray | None]
    opacity: np.ndarray
    order: np.ndarray
    visible: np.ndarray

    def ranks(self) -> np.ndarray:
        """(D,) back-to-front rank of every drawable (0 = drawn first)."""
        idx = np.lexsort((np.arange(self.order.size), self.order))
        r = np.empty(self.order.size, np.int64)
        r[idx] = np.arange(self.order.size)
        return r


@dataclass
class SourceModel:
    """A loaded model. Subclasses implement :meth:`_state`."""

    path: Path  # the model's json
    format: str  # "cubism2" | "cubism3"
    version: str  # moc format version, as the file states it
    canvas: tuple[float, float]  # (width, height) source canvas pixels
    parameters: list[SourceParameter]
    parts: list[SourcePart]
    drawables: list[SourceDrawable]
    textures: list[Path]
    hit_areas: set[str] = field(default_factory=set)
    motions: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # pose files applied, files missing

    def parameter(self, pid: str) -> SourceParameter:
        for p in self.parameters:
            if p.id == pid:
                return p
        raise KeyError(pid)

    def state(self, values: Mapping[str, float] | None = None) -> State:
        """The model with ``values`` set and every other parameter at its default.

        Pose files are applied (the framework's reset: first entry of each group shown);
        no physics, no motions, no expressions."""
        full = {p.id: p.default for p in self.parameters}
        for k, v in (values or {}).items():
            if k not in full:
                raise KeyError(k)
            full[k] = float(v)
        return self._state(full)

    def _state(self, values: dict[str, float]) -> State:  # pragma: no cover - abstract
        raise NotImplementedError


def read_json(path: Path) -> dict:
    """A model-side JSON file as a dict; BOMs and UTF-8 tolerated, errors as SourceError."""
    import json

    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SourceError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        doc = json.loads(raw.decode("utf-8-sig"))
    except (UnicodeDecodeError, ValueError) as e:
        raise SourceError(f"{path}: invalid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise SourceError(f"{path}: invalid JSON (top level is not an object)")
    return doc


def resolve_file(base: Path, rel: str, what: str, model_json: Path) -> Path:
    """``base / rel``, matched case-insensitively when the exact name is absent (real
    packages differ in case from their json); SourceError when missing."""
    p = base / rel
    if p.is_file():
        return p
    parent = p.parent
    if parent.is_dir():
        low = p.name.lower()
        for q in sorted(parent.iterdir()):
            if q.name.lower() == low and q.is_file():
                return q
    raise SourceError(f"{model_json}: {what} {rel!r} is missing")


def load_atlas(path: Path) -> np.ndarray:
    """An atlas PNG as (H, W, 4) uint8 straight alpha; SourceError when unreadable."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGBA"))
    except Exception as e:  # Pillow raises many types for broken files
        raise SourceError(f"{path}: unreadable texture ({type(e).__name__}: {e})") from None


def pose_groups(doc: dict, key_groups: str, key_id: str, key_link: str) -> list[list[tuple[str, list[str]]]]:
    """Pose-file groups as [[(part id, [linked part ids]), ...], ...]."""
    out = []
    for g in doc.get(key_groups) or []:
        if isinstance(g, dict):  # Cubism 2: {"group": [...]}
            g = g.get("group") or []
        grp = []
        for e in g:
            if isinstance(e, dict) and isinstance(e.get(key_id), str):
                grp.append((e[key_id], [x for x in (e.get(key_link) or []) if isinstance(x, str)]))
        if grp:
            out.append(grp)
    return out


def pose_reset(groups: list[list[tuple[str, list[str]]]]) -> dict[str, float]:
    """The framework's pose reset: in each group the first part and its links are shown
    (opacity 1), every other part of the group and its links hidden (0)."""
    out: dict[str, float] = {}
    for grp in groups:
        for i, (pid, links) in enumerate(grp):
            v = 1.0 if i == 0 else 0.0
            out[pid] = v
            for l in links:
                out[l] = v
    return out
