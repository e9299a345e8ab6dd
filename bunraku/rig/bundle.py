"""The ``.bunraku/`` bundle: rig.json + one little-endian binary buffer + textures/*.png.

See ``docs/format.md``. Writing is atomic (``bunraku.fsio``); reading validates everything and raises :class:`BundleError` with one sentence
that names the file and the field.
"""

from __future__ import annotations

import io
import json
import math
import os
import stat
import struct
from functools import lru_cache
from importlib import resources
from pathlib import Path, PurePosixPath

import jsonschema
import numpy as np
from PIL import Image

from bunraku import __version__
from bunraku.errors import UserError
from bunraku.fsio import write_tree
from bunraku.images import read_rgba
from bunraku.rig.model import (
    F32_MAX,
    MAX_TEXTURE_PIXELS_TOTAL,
    Canvas,
    Layer,
    Mesh,
    Parameter,
    Rig,
    RigError,
    Track,
    check_box,
    check_canvas,
    check_totals,
    validate,
)

#: The format written. Version 2 added each layer's ``blend``; a version 1 bundle is read
#: with its blend modes taken from ``meta.blend_modes`` (where the importer kept them).
#: Version 3 added each layer's ``masks`` and ``mask_inverted`` (clipping); an older
#: bundle has none (its importer baked them into the textures at rest).
FORMAT_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
RIG_JSON = "rig.json"
BUFFER_NAME = "rig.bin"
_DTYPES = {"float32": np.dtype("<f4"), "uint32": np.dtype("<u4")}
_ALIGN = 8
#: rig.json above this is refused unread (the example's is 40 KB, a big imported model's
#: a few MB).
MAX_RIG_JSON_BYTES = 64 << 20
#: rig.bin; accessors may not overlap, so this bounds all arrays together too.
MAX_BUFFER_BYTES = 256 << 20
#: One texture file (a 4096x4096 PNG of RGBA noise is about 64 MiB).
MAX_TEXTURE_BYTES = 96 << 20
#: rig.json nests at most this deep below a top-level field (``meta`` is free-form).
MAX_DEPTH = 64
_MAX_PATH = 1024  # characters in a bundle-relative path
_MAX_NAME = 255  # bytes in one path component (the usual file-system limit)
_MAX_MESSAGE = 300  # characters of an error message (schema messages quote the input)
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class BundleError(UserError, ValueError):
    """A bundle that cannot be read or written; ``str()`` is one user-facing sentence."""

    def __init__(self, path: Path | str, message: str):
        super().__init__(f"{path}: {message}")
        self.path = str(path)
        self.message = message


def _migrate_blends(meta: dict) -> tuple[dict, dict[str, str]]:
    """Version 1 -> 2: the importer's ``meta.blend_modes`` ({layer id: mode}) moves to
    the layers; entries that are not a known mode read as normal. Returns the meta
    without it and the modes."""
    from bunraku.rig.model import BLEND_MODES

    old = meta.get("blend_modes") if isinstance(meta, dict) else None
    if not isinstance(old, dict):
        return meta, {}
    rest = {k: v for k, v in meta.items() if k != "blend_modes"}
    return rest, {k: v for k, v in old.items() if isinstance(k, str) and v in BLEND_MODES}


@lru_cache(maxsize=1)
def schema() -> dict:
    """The JSON Schema of rig.json (format version 3; a version 2 document is one with no
    layer ``masks`` / ``mask_inverted``, a version 1 document one with no ``blend`` either)."""
    return json.loads(resources.files("bunraku.rig").joinpath("schema.json").read_text())


def texture_path(index: int) -> str:
    """The bundle-relative path of layer ``index``'s texture."""
    return f"textures/{index:04d}.png"


def encode_png(rgba: np.ndarray) -> bytes:
    """Deterministic PNG bytes of an (h, w, 4) uint8 image."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba, np.uint8)).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


class _BufferWriter:
    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.size = 0

    def add(self, arr: np.ndarray, dtype: str) -> dict:
        data = np.ascontiguousarray(arr, _DTYPES[dtype]).tobytes()
        acc = {"byte_offset": self.size, "dtype": dtype, "shape": list(arr.shape)}
        pad = (-len(data)) % _ALIGN
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        return acc


def rig_to_files(rig: Rig, texture_paths: list[str] | None = None) -> dict[str, bytes]:
    """Serialise a rig to {bundle-relative path: bytes}. Pure; no disk access.

    ``texture_paths`` overrides the default texture file names (used by edits that keep
    the original PNG of untouched layers)."""
    try:
        validate(rig)
    except RigError as e:
        raise BundleError("<rig>", str(e)) from None
    buf = _BufferWriter()
    files: dict[str, bytes] = {}
    layers = []
    for i, l in enumerate(rig.layers):
        tex = texture_paths[i] if texture_paths else texture_path(i)
        files[tex] = encode_png(l.texture)
        m = l.mesh
        layers.append(
            {
                "id": l.id,
                "name": l.name,
                "class": l.cls,
                "part": l.part,
                "opacity": float(l.opacity),
                "blend": l.blend,
                "masks": list(l.masks),
                "mask_inverted": l.mask_inverted,
                "box": list(l.box),
                "texture": tex,
                "mesh": {
                    "vertex_count": m.vertex_count,
                    "triangle_count": m.triangle_count,
                    "vertices": buf.add(m.vertices, "float32"),
                    "triangles": buf.add(m.triangles, "uint32"),
                    "uvs": buf.add(m.uvs, "float32"),
                },
            }
        )
    tracks = []
    for t in rig.tracks:
        d = {
            "layer": t.layer,
            "parameter": t.parameter,
            "keys": [float(k) for k in t.keys],
            "offsets": buf.add(t.offsets, "float32"),
        }
        if t.opacity is not None:
            d["opacity"] = [float(v) for v in t.opacity]
        if t.draw_order is not None:
            d["draw_order"] = [float(v) for v in t.draw_order]
        tracks.append(d)
    doc = {
        "asset": {"format": "bunraku", "version": FORMAT_VERSION, "generator": f"bunraku {__version__}"},
        "canvas": {"width": rig.canvas.width, "height": rig.canvas.height},
        "buffer": {"uri": BUFFER_NAME, "byte_length": buf.size},
        "parameters": [
            {"id": p.id, "name": p.name, "min": float(p.min), "default": float(p.default), "max": float(p.max)}
            for p in rig.parameters
        ],
        "layers": layers,
        "tracks": tracks,
        "meta": rig.meta,
    }
    files[RIG_JSON] = (json.dumps(doc, indent=1, ensure_ascii=False, allow_nan=False) + "\n").encode()
    files[BUFFER_NAME] = b"".join(buf.chunks)
    return files


def save(rig: Rig, path: Path | str, overwrite: bool = False) -> Path:
    """Write ``rig`` as the bundle directory ``path`` atomically; with ``overwrite`` it
    replaces only a previous bundle (``bunraku.fsio``)."""
    return write_tree(rig_to_files(rig), path, overwrite=overwrite, kind="bundle")


# ---------------------------------------------------------------- reading


def _field(path_parts) -> str:
    out = ""
    for p in path_parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _clip(text: str, limit: int = _MAX_MESSAGE) -> str:
    """``text`` as one line of at most ``limit`` characters (error messages quote input)."""
    text = text.replace("\r", "\\r").replace("\n", "\\n")
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _reason(e: BaseException) -> str:
    return _clip(str(e).strip() or type(e).__name__, 120)


def _safe_member(root: Path, rel: str, what: str) -> Path:
    """The real path of bundle member ``rel`` (valid Unicode: ``load`` checked all text),
    named ``what`` in errors. Raises BundleError for a path that is malformed (NUL, too
    long), leaves the bundle (absolute, ``..``, backslashes, ``~``, a symlink out) or
    cannot be resolved (a symlink loop)."""
    src = root / RIG_JSON
    if "\0" in rel:
        raise BundleError(src, f"{what}: path contains a NUL byte")
    p = PurePosixPath(rel)
    if len(rel) > _MAX_PATH or max((len(part.encode()) for part in p.parts), default=0) > _MAX_NAME:
        raise BundleError(src, f"{what}: path is too long ({len(rel):,} characters)")
    if p.is_absolute() or ".." in p.parts or "\\" in rel or rel.startswith("~"):
        raise BundleError(src, f"{what}: path {rel!r} leaves the bundle")
    try:
        base = root.resolve(strict=True)
        full = (base / p).resolve()
    except (OSError, RuntimeError) as e:  # RuntimeError: a symlink loop (Python < 3.13)
        raise BundleError(src, f"{what}: path {rel!r} cannot be resolved ({_reason(e)})") from None
    if not full.is_relative_to(base):
        raise BundleError(src, f"{what}: path {rel!r} leaves the bundle")
    return full


def _open_regular(path: Path, what: str, missing: str):
    """(binary file, size) of the regular file at the resolved member ``path``. Opened
    without following a symlink (``path`` is resolved, so one there now was swapped in
    after the check) and without blocking (a FIFO is refused, not waited on)."""
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise BundleError(path, f"{what}: {missing}") from None
    except OSError as e:
        raise BundleError(path, f"{what}: cannot be opened ({_reason(e)})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise BundleError(path, f"{what}: not a regular file")
    return os.fdopen(fd, "rb"), st.st_size


def _read_doc(root: Path) -> dict:
    """rig.json parsed: its size is checked before it is read, and JSON nested deeper than
    the parser's recursion limit is refused rather than crashing it."""
    src = root / RIG_JSON
    f, size = _open_regular(_safe_member(root, RIG_JSON, RIG_JSON), RIG_JSON, "file is missing")
    with f:
        if size > MAX_RIG_JSON_BYTES:
            raise BundleError(src, f"is {size:,} bytes, above the limit of {MAX_RIG_JSON_BYTES:,}")
        raw = f.read(MAX_RIG_JSON_BYTES + 1)
    try:
        doc = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant, parse_float=_finite_float)
    except RecursionError:
        raise BundleError(src, f"nested too deeply (the limit is {MAX_DEPTH} levels)") from None
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as e:
        raise BundleError(src, f"invalid JSON ({_reason(e)})") from None
    if not isinstance(doc, dict):
        raise BundleError(src, "top level is not an object")
    return doc


def _encodable(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _tree_problem(doc: dict, limit: int) -> str | None:
    """What makes ``doc`` unsafe to walk or print, named by its top-level field: containers
    nested more than ``limit`` deep (the field's own value is level 1), or text no UTF-8
    output can hold (a lone surrogate escape such as ``\\ud800``). None when it is fine.
    Iterative: a recursive walk is what this guards against."""
    surrogate = "text holds a lone surrogate escape (not valid Unicode)"
    for key, value in doc.items():
        if not _encodable(key):
            return f"(top level): {surrogate}"
        field = _clip(key, 40)
        stack = [(value, 1)]
        while stack:
            v, depth = stack.pop()
            if isinstance(v, str) and not _encodable(v):
                return f"{field}: {surrogate}"
            if not isinstance(v, (dict, list)):
                continue
            if depth > limit:
                return f"{field}: nested more than {limit} levels deep"
            for c in [*v.keys(), *v.values()] if isinstance(v, dict) else v:
                if isinstance(c, (dict, list)):
                    stack.append((c, depth + 1))
                elif isinstance(c, str) and not _encodable(c):
                    return f"{field}: {surrogate}"
    return None


def _int_accessor(acc: dict) -> None:
    acc["byte_offset"] = int(acc["byte_offset"])
    acc["shape"] = [int(n) for n in acc["shape"]]


def _integers(doc: dict) -> None:
    """Turn every integer field into a Python int, in place. JSON Schema's "integer"
    accepts integral floats (``79.0``, ``1e30``), so this is how they are read; all size
    arithmetic below is then exact (no int64 overflow)."""
    for k in ("width", "height"):
        doc["canvas"][k] = int(doc["canvas"][k])
    doc["buffer"]["byte_length"] = int(doc["buffer"]["byte_length"])
    for d in doc["layers"]:
        d["box"] = [int(v) for v in d["box"]]
        m = d["mesh"]
        m["vertex_count"], m["triangle_count"] = int(m["vertex_count"]), int(m["triangle_count"])
        for k in ("vertices", "triangles", "uvs"):
            _int_accessor(m[k])
    for t in doc["tracks"]:
        _int_accessor(t["offsets"])


def _accessors(doc: dict, src: Path) -> list[tuple[str, dict, tuple[int, ...]]]:
    """(field, accessor, shape the counts give) for every array, in rig.json order."""
    out = []
    counts = {}
    for i, d in enumerate(doc["layers"]):
        m = d["mesh"]
        nv, nt = m["vertex_count"], m["triangle_count"]
        counts[d["id"]] = nv
        for k, shape in (("vertices", (nv, 2)), ("triangles", (nt, 3)), ("uvs", (nv, 2))):
            out.append((f"layers[{i}].mesh.{k}", m[k], shape))
    for i, t in enumerate(doc["tracks"]):
        if t["layer"] not in counts:
            raise BundleError(src, f"tracks[{i}].layer: no layer with id {_clip(repr(t['layer']), 80)}")
        out.append((f"tracks[{i}].offsets", t["offsets"], (len(t["keys"]), counts[t["layer"]], 2)))
    return out


def _check_layout(accessors, byte_length: int, src: Path) -> None:
    """Every accessor (its dtype and alignment already held by the schema) has the counts'
    shape, lies inside the buffer, and overlaps no other (so their arrays together never
    exceed the buffer: nothing is allocated from a declared number before this holds)."""
    spans = []
    for what, acc, shape in accessors:
        if tuple(acc["shape"]) != shape:
            raise BundleError(src, _clip(f"{what}: shape {acc['shape']} disagrees with the counts {list(shape)}"))
        start = acc["byte_offset"]
        end = start + math.prod(shape) * _DTYPES[acc["dtype"]].itemsize
        if end > byte_length:
            raise BundleError(src, _clip(f"{what}: reaches byte {end} past the buffer's {byte_length} bytes"))
        if end > start:
            spans.append((start, end, what))
    spans.sort(key=lambda s: s[:2])
    for (_, prev_end, prev), (start, _, what) in zip(spans, spans[1:]):
        if start < prev_end:
            raise BundleError(src, f"{what}: overlaps {prev} in the buffer")


def _read_array(f, acc: dict, shape: tuple[int, ...], what: str, src: Path) -> np.ndarray:
    """Read one accessor (already checked by ``_check_layout``) from the open buffer."""
    arr = np.empty(shape, _DTYPES[acc["dtype"]])
    if arr.size:
        f.seek(acc["byte_offset"])
        if f.readinto(arr.reshape(-1).view(np.uint8)) != arr.nbytes:
            raise BundleError(src, f"{what}: the buffer ended early (it changed while being read)")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise BundleError(src, f"{what}: non-finite number")
    return arr


def _png_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, or None when there is none."""
    if len(data) < 24 or data[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", data[16:24])


def _read_png(root: Path, rel: str, where: str, box: list[int]) -> np.ndarray:
    """Layer ``where``'s texture: a PNG inside the bundle whose header size equals its box
    (checked before any pixel is decoded), decoded by the tool's one image reader."""
    what = f"{where}.texture"
    f = _safe_member(root, rel, what)
    fh, size = _open_regular(f, what, "texture file is missing")
    with fh:
        if size > MAX_TEXTURE_BYTES:
            raise BundleError(f, f"{what}: the file is {size:,} bytes, above the limit of {MAX_TEXTURE_BYTES:,}")
        data = fh.read(MAX_TEXTURE_BYTES + 1)
    if not data.startswith(_PNG_SIGNATURE):
        raise BundleError(f, f"{what}: not a PNG file")
    wh = _png_size(data)
    if wh is None:
        raise BundleError(f, f"{what}: unreadable PNG (no IHDR chunk)")
    w, h = box[2], box[3]
    if wh != (w, h):
        raise BundleError(root / RIG_JSON, f"{where}.box: texture is {wh[0]}x{wh[1]} but the box says {w}x{h}")
    try:
        return read_rgba(data, what, max_pixels=w * h, min_side=1)
    except UserError as e:
        raise BundleError(f, str(e)) from None


def _f32(v: int | float, what: str, src: Path) -> float:
    """A JSON number (finite: see ``_finite_float``) as a float that is finite in float32
    too (``1e39`` is not; an integer of 400 digits is not even a float)."""
    if not abs(v) <= F32_MAX:  # exact for ints of any size
        raise BundleError(src, f"{what}: {_clip(repr(v), 40)} is not a finite float32 number")
    return float(v)


def _float32s(values: list, what: str, src: Path) -> np.ndarray:
    return np.array([_f32(v, f"{what}[{j}]", src) for j, v in enumerate(values)], np.float32)


def _check_sizes(doc: dict, src: Path) -> None:
    """Every box within bounds, all textures together and all vertex and triangle counts
    together within the limits: checked before anything is opened, so declared sizes cost
    nothing."""
    m = [d["mesh"] for d in doc["layers"]]
    try:
        check_totals(sum(x["vertex_count"] for x in m), sum(x["triangle_count"] for x in m))
    except RigError as e:
        raise BundleError(src, str(e)) from None
    total = 0
    for i, d in enumerate(doc["layers"]):
        try:
            check_box(d["box"], f"layers[{i}]")
        except RigError as e:
            raise BundleError(src, _clip(str(e))) from None
        total += d["box"][2] * d["box"][3]
        if total > MAX_TEXTURE_PIXELS_TOTAL:
            raise BundleError(
                src, f"layers[{i}].box: the layer textures add up to more than {MAX_TEXTURE_PIXELS_TOTAL:,} pixels"
            )


def load(path: Path | str) -> Rig:
    """Read and fully validate a bundle directory. Raises BundleError (one line naming the
    file and the field) for anything malformed; reads only what rig.json references, each
    size checked against the limits and the real files before anything is allocated."""
    root = Path(path)
    src = root / RIG_JSON
    if not root.exists():
        raise BundleError(root, "no such bundle")
    if not root.is_dir():
        raise BundleError(root, "not a bundle directory (expected a folder holding rig.json)")
    if not src.is_file():
        raise BundleError(root, f"not a bundle: {RIG_JSON} is missing")
    doc = _read_doc(root)
    asset = doc.get("asset")
    if not isinstance(asset, dict) or "version" not in asset:
        raise BundleError(src, "asset.version: missing schema version")
    version = asset.get("version")
    if type(version) is not int or version not in READABLE_VERSIONS:
        raise BundleError(
            src, f"asset.version: schema version {_clip(repr(version), 40)} is not supported "
            f"(this is {FORMAT_VERSION})"
        )
    problem = _tree_problem(doc, MAX_DEPTH)
    if problem is not None:
        raise BundleError(src, problem)
    err = jsonschema.exceptions.best_match(jsonschema.Draft202012Validator(schema()).iter_errors(doc))
    if err is not None:
        raise BundleError(src, _clip(f"{_field(err.absolute_path)}: {err.message}"))
    _integers(doc)
    try:
        check_canvas(doc["canvas"]["width"], doc["canvas"]["height"])
    except RigError as e:
        raise BundleError(src, _clip(str(e))) from None
    _check_sizes(doc, src)
    accessors = _accessors(doc, src)

    bpath = _safe_member(root, doc["buffer"]["uri"], "buffer.uri")
    f, size = _open_regular(bpath, "buffer.uri", "buffer file is missing")
    with f:
        if size > MAX_BUFFER_BYTES:
            raise BundleError(bpath, f"the buffer is {size:,} bytes, above the limit of {MAX_BUFFER_BYTES:,}")
        declared = doc["buffer"]["byte_length"]
        if size != declared:
            state = "truncated" if size < declared else "longer than declared"
            raise BundleError(bpath, f"buffer is {state}: {size} bytes, buffer.byte_length says {declared}")
        _check_layout(accessors, size, src)
        arrays = [_read_array(f, acc, shape, what, src) for what, acc, shape in accessors]

    meta = doc.get("meta", {})
    if version == 1:
        if any("blend" in d for d in doc["layers"]):
            raise BundleError(src, "layers: a version 1 bundle has no layer blend (that is version 2)")
        meta, old = _migrate_blends(meta)
        for d in doc["layers"]:
            d["blend"] = old.get(d["id"], "normal")
    if version < 3 and any("masks" in d or "mask_inverted" in d for d in doc["layers"]):
        raise BundleError(src, f"layers: a version {version} bundle has no layer masks (that is version 3)")
    layers = []
    for i, d in enumerate(doc["layers"]):
        verts, tris, uvs = arrays[3 * i : 3 * i + 3]
        nv = d["mesh"]["vertex_count"]
        if tris.size and int(tris.max()) >= nv:
            raise BundleError(src, f"layers[{i}].mesh.triangles: index {int(tris.max())} out of range (vertex_count {nv})")
        tex = _read_png(root, d["texture"], f"layers[{i}]", d["box"])
        layers.append(
            Layer(
                id=d["id"],
                name=d["name"],
                cls=d["class"],
                texture=tex,
                box=tuple(d["box"]),
                mesh=Mesh(verts, tris.astype(np.int32), uvs),
                opacity=float(d.get("opacity", 1.0)),
                part=d.get("part", ""),
                blend=d.get("blend", "normal"),
                masks=tuple(d.get("masks", ())),
                mask_inverted=d.get("mask_inverted", False),
            )
        )
    tracks = []
    for i, d in enumerate(doc["tracks"]):
        what = f"tracks[{i}]"
        k = len(d["keys"])
        for name in ("opacity", "draw_order"):
            if name in d and len(d[name]) != k:
                raise BundleError(src, f"{what}.{name}: {len(d[name])} values for {k} keys")
        tracks.append(
            Track(
                layer=d["layer"],
                parameter=d["parameter"],
                keys=_float32s(d["keys"], f"{what}.keys", src),
                offsets=arrays[3 * len(layers) + i],
                opacity=_float32s(d["opacity"], f"{what}.opacity", src) if "opacity" in d else None,
                draw_order=_float32s(d["draw_order"], f"{what}.draw_order", src) if "draw_order" in d else None,
            )
        )
    rig = Rig(
        canvas=Canvas(doc["canvas"]["width"], doc["canvas"]["height"]),
        layers=layers,
        parameters=[
            Parameter(
                p["id"], *(_f32(p[k], f"parameters[{i}].{k}", src) for k in ("min", "default", "max")), p.get("name", "")
            )
            for i, p in enumerate(doc["parameters"])
        ],
        tracks=tracks,
        meta=meta,
    )
    try:
        validate(rig)
    except RigError as e:
        raise BundleError(src, _clip(str(e))) from None  # messages quote ids of any length
    return rig


def texture_paths(path: Path | str) -> list[str]:
    """The texture path of every layer as written in a bundle's rig.json (a bundle that
    ``load`` accepted)."""
    return [d["texture"] for d in _read_doc(Path(path))["layers"]]


def _reject_constant(name: str):
    raise ValueError(f"non-finite number {name}")


def _finite_float(text: str) -> float:
    # 1e309 would parse as inf: refused here, so no NaN or Infinity reaches a rig or the
    # JSON that info/pose print
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"number {_clip(text, 40)} is out of range")
    return v
