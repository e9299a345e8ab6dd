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

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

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


class MissingFile(SourceError):
    """A file the model json names is not there. Callers treat a missing *optional* file
    (display info, pose) as a note, as real packages often lack one; every other
    SourceError refuses the model."""


def read_json(path: Path) -> dict:
    """A model-side JSON file as a dict; BOMs and UTF-8 tolerated, errors as SourceError."""
    import json

    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SourceError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        doc = json.loads(raw.decode("utf-8-sig"))
    except RecursionError:  # the parser recurses once per level of nesting
        raise SourceError(f"{path}: invalid JSON (nested too deeply)") from None
    except (UnicodeDecodeError, ValueError) as e:
        raise SourceError(f"{path}: invalid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise SourceError(f"{path}: invalid JSON (top level is not an object)")
    return doc


def first_line(e: BaseException) -> str:
    """An exception as ``Type: first line of its message``, for one-line errors."""
    msg = str(e).strip()
    return f"{type(e).__name__}: {msg.splitlines()[0]}" if msg else type(e).__name__


def show(value: object) -> str:
    """A JSON value for an error line: its repr, cut short and always on one line."""
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


_JSON_TYPES = {dict: "an object", list: "a list", str: "a string"}


def expect(value: object, kind: type, where: str) -> object:
    """``value`` if it is of JSON type ``kind`` (``dict``, ``list`` or ``str``), else a
    SourceError "``where`` is <value>, not <a list>" (``where`` = "file: field")."""
    if not isinstance(value, kind):
        raise SourceError(f"{where} is {show(value)}, not {_JSON_TYPES[kind]}")
    return value


def optional_list(doc: dict, key: str, where: str) -> list:
    """``doc[key]`` as a list; absent or null is empty; anything else is refused."""
    v = doc.get(key)
    return [] if v is None else expect(v, list, f"{where}{key}")


def _inside(path: Path, root: Path, where: str, rel: str) -> None:
    """Refuse ``path`` unless it resolves (symlinks followed) to a place under ``root``."""
    try:
        real = path.resolve()
    except (OSError, RuntimeError):  # a symlink loop, a name the OS refuses
        raise SourceError(f"{where} {show(rel)} cannot be resolved (a symlink loop or a bad name)") from None
    if real != root and root not in real.parents:
        raise SourceError(f"{where} {show(rel)} points outside the model's folder {root}")


def model_path(base: Path, rel: object, field: str, model_json: Path) -> Path:
    """``base / rel`` for the path ``rel`` that field ``field`` of ``model_json`` gives,
    ``base`` being the model's folder. A model may only name its own files: ``rel`` must
    be a non-empty relative path string that stays inside ``base`` once ``..`` and
    symlinks are resolved; otherwise SourceError naming the json and the field. Nothing
    is read and the file need not exist."""
    where = f"{model_json}: {field}"
    expect(rel, str, where)
    if not rel.strip():
        raise SourceError(f"{where} is an empty file name")
    if "\0" in rel:
        raise SourceError(f"{where} {show(rel)} contains a NUL byte")
    if Path(rel).is_absolute():
        raise SourceError(f"{where} {show(rel)} is an absolute path; a model may only name files in its own folder")
    p = base / rel
    _inside(p, base.resolve(), where, rel)
    return p


def is_file(path: Path) -> bool:
    """``path.is_file()``, False where the OS refuses the name (too long, say)."""
    try:
        return path.is_file()
    except OSError:
        return False


def resolve_file(base: Path, rel: object, what: str, model_json: Path, field: str) -> Path:
    """The file field ``field`` of ``model_json`` names (see :func:`model_path`), matched
    case-insensitively when the exact name is absent (real packages differ in case from
    their json); MissingFile when absent, SourceError when it is not a model file."""
    p = model_path(base, rel, field, model_json)
    try:
        if p.is_file():
            return p
        parent = p.parent
        if parent.is_dir():
            low = p.name.lower()
            for q in sorted(parent.iterdir()):
                if q.name.lower() == low and q.is_file():
                    # a differently cased twin may be a symlink of its own
                    _inside(q, base.resolve(), f"{model_json}: {field}", rel)
                    return q
    except OSError as e:  # a name too long, a folder we may not list
        raise SourceError(f"{model_json}: {field} {show(rel)} cannot be read ({e.strerror or e})") from None
    raise MissingFile(f"{model_json}: {what} {show(rel)} is missing")


def motion_files(motions: object, field: str, file_key: str, sound_key: str, base: Path,
                 model_json: Path, notes: list[str] | None = None) -> list[Path]:
    """The motion files a model json's ``{group: [{File, Sound?}, ...]}`` (at ``field``;
    key spelling per format) names and that exist. A motion or sound path that is absolute
    or leaves the model's folder is never read: the entry is skipped, with a line in
    ``notes`` (a rig needs no motion; real web packages write ``/mtn/idle.mtn`` paths). A
    group or entry of the wrong type is a SourceError."""
    if motions is None:
        return []
    expect(motions, dict, f"{model_json}: {field}")
    out = []
    for name in motions:
        where = f"{field}.{name}"
        for i, mo in enumerate(optional_list(motions, name, f"{model_json}: {field}.")):
            expect(mo, dict, f"{model_json}: {where}[{i}]")
            try:
                if mo.get(sound_key) not in (None, ""):
                    model_path(base, mo[sound_key], f"{where}[{i}].{sound_key}", model_json)
                if mo.get(file_key) is not None:
                    f = model_path(base, mo[file_key], f"{where}[{i}].{file_key}", model_json)
                    if is_file(f):
                        out.append(f)
            except SourceError as e:
                if notes is None:
                    raise
                notes.append(f"motion skipped, not read: {str(e).removeprefix(f'{model_json}: ')}")
    return out


def hit_ids(doc: dict, key: str, id_key: str, model_json: Path) -> set[str]:
    """The ids of a model json's hit areas (``[{Id, Name}, ...]`` at ``key``); entries
    without a string id are skipped, a list or entry of the wrong type is refused."""
    out = set()
    for i, h in enumerate(optional_list(doc, key, f"{model_json}: ")):
        expect(h, dict, f"{model_json}: {key}[{i}]")
        if isinstance(h.get(id_key), str):
            out.add(h[id_key])
    return out


#: The largest moc file read (real ones are at most a few MB: Gantzert's .moc3 is 1.3 MB).
MAX_MOC_BYTES = 64 << 20


def read_moc(path: Path) -> bytes:
    """A moc file's bytes, its size checked before it is read; SourceError when it is
    larger than MAX_MOC_BYTES or unreadable."""
    try:
        size = path.stat().st_size
        if size > MAX_MOC_BYTES:
            raise SourceError(f"{path}: {size:,} bytes, larger than any moc ({MAX_MOC_BYTES:,} at most)")
        return path.read_bytes()
    except OSError as e:
        raise SourceError(f"{path}: cannot read ({e.strerror or e})") from None


#: Atlases of real models are up to 8192 x 8192 (Mao, Ren); more is refused before
#: decoding. Above the tool's MAX_PIXELS because an atlas is read once and sampled, not
#: composited whole.
MAX_ATLAS_PIXELS = 8192 * 8192


def load_atlas(path: Path) -> np.ndarray:
    """An atlas image as (H, W, 4) uint8 straight alpha, read through the tool's one
    image reader with the atlas pixel limit; SourceError when unreadable or too large."""
    from bunraku.images import read_rgba

    try:
        return read_rgba(path, f"{path}: texture", max_pixels=MAX_ATLAS_PIXELS)
    except SourceError:
        raise
    except UserError as e:
        raise SourceError(str(e)) from None


def pose_groups(doc: dict, key_groups: str, key_id: str, key_link: str,
                path: Path) -> list[list[tuple[str, list[str]]]]:
    """Pose-file groups as [[(part id, [linked part ids]), ...], ...]. Cubism 3+:
    ``Groups: [[{Id, Link}, ...], ...]``; Cubism 2: ``parts_visible: [{group: [{id,
    link}, ...]}, ...]``. A group or entry of the wrong type is a SourceError naming
    ``path`` and the field."""
    out = []
    for gi, g in enumerate(optional_list(doc, key_groups, f"{path}: ")):
        field = f"{key_groups}[{gi}]"
        if isinstance(g, dict):  # Cubism 2: {"group": [...]}
            field += ".group"
            g = optional_list(g, "group", f"{path}: {key_groups}[{gi}].")
        expect(g, list, f"{path}: {field}")
        grp = []
        for ei, e in enumerate(g):
            expect(e, dict, f"{path}: {field}[{ei}]")
            pid = expect(e.get(key_id), str, f"{path}: {field}[{ei}].{key_id}")
            links = optional_list(e, key_link, f"{path}: {field}[{ei}].")
            for li, x in enumerate(links):
                expect(x, str, f"{path}: {field}[{ei}].{key_link}[{li}]")
            grp.append((pid, list(links)))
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
