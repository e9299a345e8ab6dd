"""The ``.bunraku/`` bundle: rig.json + one little-endian binary buffer + textures/*.png.

See ``docs/format.md``. Writing is atomic (``bunraku.fsio``); reading validates everything and raises :class:`BundleError` with one sentence
that names the file and the field.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import warnings
from functools import lru_cache
from importlib import resources
from pathlib import Path, PurePosixPath

import jsonschema
import numpy as np
from PIL import Image

from bunraku import __version__
from bunraku.errors import UserError
from bunraku.fsio import write_tree
from bunraku.rig.model import Canvas, Layer, Mesh, Parameter, Rig, RigError, Track, validate

FORMAT_VERSION = 1
RIG_JSON = "rig.json"
BUFFER_NAME = "rig.bin"
_DTYPES = {"float32": np.dtype("<f4"), "uint32": np.dtype("<u4")}
_ALIGN = 8


class BundleError(UserError, ValueError):
    """A bundle that cannot be read or written; ``str()`` is one user-facing sentence."""

    def __init__(self, path: Path | str, message: str):
        super().__init__(f"{path}: {message}")
        self.path = str(path)
        self.message = message


@lru_cache(maxsize=1)
def schema() -> dict:
    """The JSON Schema of rig.json (format version 1)."""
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


def _safe_member(root: Path, rel: str, what: str) -> Path:
    p = PurePosixPath(rel)
    if p.is_absolute() or ".." in p.parts or "\\" in rel or rel.startswith("~"):
        raise BundleError(root / RIG_JSON, f"{what}: path {rel!r} leaves the bundle")
    full = (root / p).resolve()
    if not full.is_relative_to(root.resolve()):
        raise BundleError(root / RIG_JSON, f"{what}: path {rel!r} leaves the bundle")
    return full


def _read_array(buf: bytes, acc: dict, shape: tuple[int, ...], what: str, src: Path) -> np.ndarray:
    if tuple(acc["shape"]) != shape:
        raise BundleError(src, f"{what}: shape {acc['shape']} disagrees with the counts {list(shape)}")
    dt = _DTYPES[acc["dtype"]]
    n = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
    start = acc["byte_offset"]
    if start + n > len(buf):
        raise BundleError(src, f"{what}: reaches byte {start + n} past the buffer's {len(buf)} bytes")
    arr = np.frombuffer(buf, dt, count=int(np.prod(shape, dtype=np.int64)), offset=start).reshape(shape)
    if dt.kind == "f" and not np.isfinite(arr).all():
        raise BundleError(src, f"{what}: non-finite number")
    return arr


def _read_png(root: Path, rel: str, what: str) -> np.ndarray:
    f = _safe_member(root, rel, what)
    if not f.is_file():
        raise BundleError(f, f"{what}: texture file is missing")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(f) as im:
                if im.format != "PNG":
                    raise BundleError(f, f"{what}: not a PNG file")
                im.load()
                return np.asarray(im.convert("RGBA"))
    except BundleError:
        raise
    except Exception as e:  # Pillow raises many types for broken files
        raise BundleError(f, f"{what}: unreadable PNG ({type(e).__name__}: {e})") from None


def load(path: Path | str) -> Rig:
    """Read and fully validate a bundle directory."""
    root = Path(path)
    src = root / RIG_JSON
    if not root.exists():
        raise BundleError(root, "no such bundle")
    if not root.is_dir():
        raise BundleError(root, "not a bundle directory (expected a folder holding rig.json)")
    if not src.is_file():
        raise BundleError(root, f"not a bundle: {RIG_JSON} is missing")
    try:
        doc = json.loads(src.read_text(encoding="utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as e:
        raise BundleError(src, f"invalid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise BundleError(src, "top level is not an object")
    asset = doc.get("asset")
    if not isinstance(asset, dict) or "version" not in asset:
        raise BundleError(src, "asset.version: missing schema version")
    if asset.get("version") != FORMAT_VERSION:
        raise BundleError(
            src, f"asset.version: schema version {asset.get('version')!r} is not supported (this is {FORMAT_VERSION})"
        )
    err = jsonschema.exceptions.best_match(jsonschema.Draft202012Validator(schema()).iter_errors(doc))
    if err is not None:
        raise BundleError(src, f"{_field(err.absolute_path)}: {err.message}")

    bpath = _safe_member(root, doc["buffer"]["uri"], "buffer.uri")
    if not bpath.is_file():
        raise BundleError(bpath, "buffer.uri: buffer file is missing")
    buf = bpath.read_bytes()
    if len(buf) != doc["buffer"]["byte_length"]:
        state = "truncated" if len(buf) < doc["buffer"]["byte_length"] else "longer than declared"
        raise BundleError(
            bpath, f"buffer is {state}: {len(buf)} bytes, buffer.byte_length says {doc['buffer']['byte_length']}"
        )

    cw, ch = doc["canvas"]["width"], doc["canvas"]["height"]
    layers = []
    for i, d in enumerate(doc["layers"]):
        what = f"layers[{i}]"
        m = d["mesh"]
        nv, nt = m["vertex_count"], m["triangle_count"]
        verts = _read_array(buf, m["vertices"], (nv, 2), f"{what}.mesh.vertices", src)
        tris = _read_array(buf, m["triangles"], (nt, 3), f"{what}.mesh.triangles", src)
        uvs = _read_array(buf, m["uvs"], (nv, 2), f"{what}.mesh.uvs", src)
        if tris.size and int(tris.max()) >= nv:
            raise BundleError(src, f"{what}.mesh.triangles: index {int(tris.max())} out of range (vertex_count {nv})")
        tex = _read_png(root, d["texture"], f"{what}.texture")
        x, y, w, h = d["box"]
        if w < 1 or h < 1:
            raise BundleError(src, f"{what}.box: size {w}x{h} is not positive")
        if tex.shape[:2] != (h, w):
            raise BundleError(
                src, f"{what}.box: texture is {tex.shape[1]}x{tex.shape[0]} but the box says {w}x{h}"
            )
        layers.append(
            Layer(
                id=d["id"],
                name=d["name"],
                cls=d["class"],
                texture=tex,
                box=(x, y, w, h),
                mesh=Mesh(verts.copy(), tris.astype(np.int32), uvs.copy()),
                opacity=float(d.get("opacity", 1.0)),
                part=d.get("part", ""),
            )
        )
    counts = {l.id: l.mesh.vertex_count for l in layers}
    tracks = []
    for i, d in enumerate(doc["tracks"]):
        what = f"tracks[{i}]"
        if d["layer"] not in counts:
            raise BundleError(src, f"{what}.layer: no layer with id {d['layer']!r}")
        k = len(d["keys"])
        offs = _read_array(buf, d["offsets"], (k, counts[d["layer"]], 2), f"{what}.offsets", src)
        for name in ("opacity", "draw_order"):
            if name in d and len(d[name]) != k:
                raise BundleError(src, f"{what}.{name}: {len(d[name])} values for {k} keys")
        tracks.append(
            Track(
                layer=d["layer"],
                parameter=d["parameter"],
                keys=np.array(d["keys"], np.float32),
                offsets=offs.copy(),
                opacity=np.array(d["opacity"], np.float32) if "opacity" in d else None,
                draw_order=np.array(d["draw_order"], np.float32) if "draw_order" in d else None,
            )
        )
    rig = Rig(
        canvas=Canvas(cw, ch),
        layers=layers,
        parameters=[
            Parameter(p["id"], float(p["min"]), float(p["default"]), float(p["max"]), p.get("name", ""))
            for p in doc["parameters"]
        ],
        tracks=tracks,
        meta=doc.get("meta", {}),
    )
    try:
        validate(rig)
    except RigError as e:
        raise BundleError(src, str(e)) from None
    return rig


def texture_paths(path: Path | str) -> list[str]:
    """The texture path of every layer as written in a bundle's rig.json."""
    doc = json.loads((Path(path) / RIG_JSON).read_text(encoding="utf-8"))
    return [d["texture"] for d in doc["layers"]]


def _reject_constant(name: str):
    raise ValueError(f"non-finite number {name}")
