"""Export a Rig as an Inochi2D puppet (``.inp``, INP1), and a strict reader for it.

Layout (``docs/inochi2d-inp.md``): big-endian container ``TRNSRTS\\0`` + JSON
puppet + ``TEX_SECT`` with one PNG per layer. One Part per layer under the root node,
placed as Inochi Creator places PSD layers (node at layer centre - canvas centre,
vertices relative to the node, canvas pixels, y down). One Parameter per rig
parameter whose axis points are the union of its tracks' keys plus the range ends
(normalised to 0..1); per moved layer a ``deform`` binding holding the track's offsets at
every axis point (the runtime's own clamped linear interpolation, so the piecewise-linear
track is reproduced exactly), ``opacity`` and ``zSort`` bindings for opacity and
draw-order tracks. Inochi2D draws higher ``zsort`` first (inox2d sorts descending), so
the back layer gets the highest; ``zSort`` bindings add. ``opacity`` bindings *multiply*
the Part's opacity (``offsetOpacity *= value`` in the reference implementation), so an
opacity track becomes the factor ``track / rest`` (``track`` itself, on a Part of
opacity 1, when the rest opacity is 0): exact for one opacity parameter per layer; with
several, Inochi2D multiplies where the runtime adds.

Clipping masks (``Layer.masks``) become each Part's ``masks``: ``{"source": <mask
layer's Part uuid>, "mode": "Mask"}`` (``"DodgeMask"`` when inverted). Inochi2D draws a
mask into the stencil buffer wherever the source's texture alpha exceeds a threshold,
never reading the source's opacity (nor, in the reference runtime, its ``enabled``
flag: ``renderMask`` draws the source unconditionally); the reference runtime
takes that threshold from the *source* Part, inox2d from the *masked* one, so every Part
gets the same ``mask_threshold``, 0.5: a stencil is 0 or 1, and 0.5 is the cut closest to
Cubism's soft cover pixel by pixel (the 50 % contour of an antialiased edge). A mask layer
of rest opacity 0 stays an *enabled* Part of opacity 0: both runtimes draw it invisibly and
still mask with it, which relies on nothing but the mask shader (``enabled: false`` would
also hide it in Inochi2D, but readers differ in what else a disabled node skips).

Two things the format's readers need that its name does not say (measured against
Inochi2D 0.8.7 and inox2d, issue #25): textures are stored **premultiplied** (Inochi2D
blends with ``GL_ONE, GL_ONE_MINUS_SRC_ALPHA``, as its own writer premultiplies; a
fully transparent texel is zero), and a 1-D parameter gets **two** Y axis points, 0 and
1, with every value and ``isSet`` entry repeated along Y (inox2d's interpolation divides
by the Y span and gives NaN for a single point; Inochi2D's deforms are the same either
way).
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from bunraku.errors import UserError
from bunraku.export.checks import (
    MAX_FLOAT32_PX,
    MAX_U16_VERTICES,
    canvas_size,
    require_boxes,
    require_float32_parameters,
    require_opacity_tracks,
    require_reach,
    require_text,
    require_textures,
    require_u16_meshes,
)
from bunraku.fsio import check_output, write_file
from bunraku.render.textures import premultiply, quantize8
from bunraku.rig.bundle import encode_png
from bunraku.rig.model import Rig

MAGIC = b"TRNSRTS\0"
TEX_MAGIC = b"TEX_SECT"
EXT_MAGIC = b"EXT_SECT"
NO_TEXTURE = 4294967295
ROOT_UUID = 1
PART_UUID0 = 1000
PARAM_UUID0 = 100000
#: Most binding values (numbers) a puppet may hold. Every binding of a parameter holds a
#: value at each of its axis points, the union of all its tracks' keys, so a small file
#: of many tracks with distinct keys asks for the square of its size (and the JSON text
#: costs ~100 B a number to build).
MAX_BINDING_VALUES = 2**23


class InpError(ValueError):
    """An .inp that a strict Inochi2D reader would reject; the message says where."""


#: The alpha above which a mask source's texel enters the stencil, on every Part (see the
#: module docstring). Measured at rest on imported sample models against Cubism's soft
#: cover (the clipped layers' alpha, L1): 0.18-6.7 % at 0.5; 0.54-19 % at 0, 0.20-7.1 % at 0.75.
MASK_THRESHOLD = 0.5
#: ``Layer.mask_inverted`` as Inochi2D's masking modes.
MASK_MODE = {False: "Mask", True: "DodgeMask"}

#: ``Layer.blend`` as Inochi2D's blend mode names (its LinearDodge adds, as Cubism's additive does).
INOCHI_BLEND = {"normal": "Normal", "additive": "LinearDodge", "multiply": "Multiply"}


def _axis(rig: Rig, pid: str) -> np.ndarray:
    """Axis points of a parameter in its own units: range ends plus every track key."""
    p = rig.parameter(pid)
    pts = {float(p.min), float(p.max)}
    for t in rig.tracks_of(pid):
        pts.update(float(min(max(k, p.min), p.max)) for k in t.keys)
    return np.array(sorted(pts))


def _at(keys: np.ndarray, values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The runtime's clamped piecewise-linear interpolation of (K, ...) ``values`` at x."""
    k = keys.astype(np.float64)
    flat = values.reshape(k.size, -1).astype(np.float64)
    out = np.stack([np.interp(x, k, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return out.reshape((x.size,) + values.shape[1:])


def puppet_json(rig: Rig, name: str) -> dict:
    """The JSON puppet (textures are referenced by layer index)."""
    s = rig.canvas.scale
    cx, cy = rig.canvas.width / 2.0, rig.canvas.height / 2.0
    n_layers = len(rig.layers)
    # a Part of rest opacity 0 is written at 1 only where opacity bindings carry the track
    # (they multiply); without them it stays at 0 (a hidden mask layer: still a mask)
    faded = {t.layer for t in rig.tracks if t.opacity is not None}
    mask_of = rig.mask_indices()
    parts = []
    for i, l in enumerate(rig.layers):
        x, y, w, h = l.box
        centre = np.array([x + w / 2.0, y + h / 2.0])
        verts = rig.canvas.to_pixels(l.mesh.vertices) - centre
        parts.append({
            "uuid": PART_UUID0 + i, "name": l.name or l.id, "type": "Part", "enabled": True,
            "zsort": float(n_layers - 1 - i),
            "transform": {"trans": [float(centre[0] - cx), float(centre[1] - cy), 0.0],
                          "rot": [0.0, 0.0, 0.0], "scale": [1.0, 1.0]},
            "lockToRoot": False, "children": [],
            "mesh": {"verts": np.round(verts, 4).reshape(-1).tolist(),
                     "uvs": l.mesh.uvs.astype(np.float64).reshape(-1).tolist(),
                     "indices": l.mesh.triangles.reshape(-1).astype(int).tolist(),
                     "origin": [0.0, 0.0]},
            "textures": [i, NO_TEXTURE, NO_TEXTURE], "blend_mode": INOCHI_BLEND[l.blend],
            "tint": [1.0, 1.0, 1.0], "screenTint": [0.0, 0.0, 0.0], "emissionStrength": 1.0,
            "opacity": float(l.opacity) if l.opacity > 0 or l.id not in faded else 1.0,
            "mask_threshold": MASK_THRESHOLD,
            "masks": [{"source": PART_UUID0 + m, "mode": MASK_MODE[l.mask_inverted]} for m in mask_of[i]],
        })
    index = {l.id: i for i, l in enumerate(rig.layers)}
    params = []
    for pi, p in enumerate(rig.parameters):
        ax = _axis(rig, p.id)
        norm = ((ax - p.min) / (p.max - p.min)).tolist()
        bindings = []
        for t in rig.tracks_of(p.id):
            li = index[t.layer]
            uuid = PART_UUID0 + li
            n_ax = ax.size

            def binding(kind: str, vals: list) -> dict:
                # each X value repeated at both Y axis points (see the module docstring)
                return {"node": uuid, "param_name": kind, "values": [[v, v] for v in vals],
                        "isSet": [[True, True] for _ in range(n_ax)], "interpolate_mode": "Linear"}

            if np.any(t.offsets != 0):
                off = _at(t.keys, t.offsets * s, ax)  # (A, N, 2) px
                bindings.append(binding("deform", [np.round(o, 5).tolist() for o in off]))
            if t.opacity is not None:
                rest = float(rig.layers[li].opacity)
                op = np.clip(_at(t.keys, t.opacity, ax), 0.0, 1.0) / (rest if rest > 0 else 1.0)
                bindings.append(binding("opacity", [float(v) for v in op]))
            if t.draw_order is not None:
                dz = -_at(t.keys, t.draw_order - li, ax)  # further front = lower zsort
                bindings.append(binding("zSort", [float(v) for v in dz]))
        params.append({
            "uuid": PARAM_UUID0 + pi, "name": p.id, "is_vec2": False,
            "min": [float(p.min), 0.0], "max": [float(p.max), 1.0],
            "defaults": [float(p.default), 0.0], "axis_points": [norm, [0.0, 1.0]],
            "merge_mode": "Additive", "bindings": bindings,
        })
    return {
        "meta": {"name": name, "version": "1.0-alpha", "rigger": "bunraku", "artist": "",
                 "rights": None, "copyright": "", "licenseURL": "", "contact": "", "reference": "",
                 "thumbnailId": NO_TEXTURE, "preservePixels": False},
        "physics": {"pixelsPerMeter": 1000, "gravity": 9.8},
        "nodes": {"uuid": ROOT_UUID, "name": "Root", "type": "Node", "enabled": True, "zsort": 0.0,
                  "transform": {"trans": [0.0, 0.0, 0.0], "rot": [0.0, 0.0, 0.0], "scale": [1.0, 1.0]},
                  "lockToRoot": False, "children": parts},
        "param": params,
        "automation": [],
    }


def binding_values(rig: Rig) -> int:
    """How many numbers the parameter bindings of ``puppet_json`` hold (each value twice:
    at both Y axis points)."""
    axis: dict[str, set[float]] = {p.id: {float(p.min), float(p.max)} for p in rig.parameters}
    clamp = {p.id: p.clamp for p in rig.parameters}
    for t in rig.tracks:
        axis[t.parameter].update(clamp[t.parameter](float(k)) for k in t.keys)
    total = 0
    for t in rig.tracks:
        per_point = (2 * t.offsets.shape[1] if np.any(t.offsets != 0) else 0) \
            + (t.opacity is not None) + (t.draw_order is not None)
        total += 2 * len(axis[t.parameter]) * per_point
    return total


def check_rig(rig: Rig) -> None:
    """Raise UserError (one line) for anything in a valid rig that Inochi2D cannot hold:
    it keeps positions and parameters in float32 and indexes vertices with 16 bits."""
    require_u16_meshes(rig, "Inochi2D's limit")
    require_text(rig)
    require_textures(rig, "Inochi2D")
    canvas_size(rig, "Inochi2D", MAX_FLOAT32_PX)
    require_float32_parameters(rig, "Inochi2D")
    require_opacity_tracks(rig, "Inochi2D")
    require_boxes(rig, "Inochi2D", MAX_FLOAT32_PX)
    require_reach(rig, "Inochi2D")
    n = binding_values(rig)
    if n > MAX_BINDING_VALUES:
        raise UserError(
            f"rig: its parameter bindings would hold {n:,} numbers (every track valued at "
            f"every key of its parameter), above the exporter's {MAX_BINDING_VALUES:,}"
        )


def inp_bytes(rig: Rig, name: str = "bunraku") -> bytes:
    """The whole .inp file; UserError for a rig Inochi2D cannot hold (check_rig)."""
    check_rig(rig)
    payload = json.dumps(puppet_json(rig, name), separators=(",", ":")).encode("utf-8")
    out = io.BytesIO()
    out.write(MAGIC + struct.pack(">I", len(payload)) + payload)
    out.write(TEX_MAGIC + struct.pack(">I", len(rig.layers)))
    for l in rig.layers:
        png = encode_png(quantize8(premultiply(l.texture)))  # premultiplied, as Inochi2D blends
        out.write(struct.pack(">IB", len(png), 0) + png)
    return out.getvalue()


# -- strict reader (for tests and round trips) ----------------------------------------------


@dataclass
class Puppet:
    """What the reader found: the JSON, the decoded textures (as stored: premultiplied
    RGBA), and the parts in document order (root's children)."""

    doc: dict
    textures: list[np.ndarray]
    parts: list[dict]

    def param(self, name: str) -> dict:
        return next(p for p in self.doc["param"] if p["name"] == name)

    def masks(self) -> list[list[tuple[int, str]]]:
        """Per part, its masks as (index of the source in ``parts``, mode)."""
        index = {p["uuid"]: i for i, p in enumerate(self.parts)}
        return [[(index[m["source"]], m["mode"]) for m in p["masks"]] for p in self.parts]

    def vertices(self, values: dict[str, float] | None = None) -> list[np.ndarray]:
        """Every part's vertices (N, 2) in document pixels relative to the document
        centre, y down, evaluated the way Inochi2D does for 1-D additive parameters."""
        values = values or {}
        out = {}
        for part in self.parts:
            v = np.asarray(part["mesh"]["verts"], np.float64).reshape(-1, 2)
            out[part["uuid"]] = v + np.asarray(part["transform"]["trans"][:2])
        for p, i, j, w in self._brackets(values):
            for b in p["bindings"]:
                if b["param_name"] != "deform":
                    continue
                a, c = (np.asarray(b["values"][k][0], np.float64) for k in (i, j))
                out[b["node"]] = out[b["node"]] + (1.0 - w) * a + w * c
        return [out[p["uuid"]] for p in self.parts]

    def opacities(self, values: dict[str, float] | None = None) -> np.ndarray:
        """Every part's opacity: its own times every ``opacity`` binding's factor,
        clamped to [0, 1], as Inochi2D does."""
        values = values or {}
        out = {p["uuid"]: float(p["opacity"]) for p in self.parts}
        for p, i, j, w in self._brackets(values):
            for b in p["bindings"]:
                if b["param_name"] == "opacity":
                    out[b["node"]] *= (1.0 - w) * b["values"][i][0] + w * b["values"][j][0]
        return np.clip([out[p["uuid"]] for p in self.parts], 0.0, 1.0)

    def _brackets(self, values: dict[str, float]):
        """Per parameter: (param, left axis point, right axis point, blend)."""
        for p in self.doc["param"]:
            x = float(values.get(p["name"], p["defaults"][0]))
            t = (x - p["min"][0]) / (p["max"][0] - p["min"][0])
            ax = np.asarray(p["axis_points"][0], np.float64)
            t = min(max(t, ax[0]), ax[-1])
            i = min(int(np.searchsorted(ax, t, side="right")) - 1, max(ax.size - 2, 0))
            j = min(i + 1, ax.size - 1)
            yield p, i, j, (0.0 if j == i else (t - ax[i]) / (ax[j] - ax[i]))


def _need(cond: bool, msg: str) -> None:
    if not cond:
        raise InpError(msg)


def read_inp(data: bytes) -> Puppet:
    """Parse and check an .inp as strictly as Inochi2D's loaders: container, counts,
    u16 indices, texture references, binding value grids."""
    _need(data[:8] == MAGIC, "not an INP1 file (magic)")
    (n,) = struct.unpack_from(">I", data, 8)
    _need(12 + n + 12 <= len(data), "JSON payload runs past the end of the file")
    doc = json.loads(data[12 : 12 + n].decode("utf-8"))
    pos = 12 + n
    _need(data[pos : pos + 8] == TEX_MAGIC, "TEX_SECT missing after the JSON payload")
    (count,) = struct.unpack_from(">I", data, pos + 8)
    pos += 12
    textures = []
    for i in range(count):
        length, enc = struct.unpack_from(">IB", data, pos)
        pos += 5
        _need(enc in (0, 1), f"texture {i}: encoding {enc} (only PNG/TGA are readable everywhere)")
        _need(pos + length <= len(data), f"texture {i}: payload runs past the end")
        textures.append(np.asarray(Image.open(io.BytesIO(data[pos : pos + length])).convert("RGBA")))
        pos += length
    if pos < len(data):
        _need(data[pos : pos + 8] == EXT_MAGIC, "trailing bytes that are not an EXT_SECT")
    for key in ("meta", "physics", "nodes", "param"):
        _need(key in doc, f"puppet JSON lacks {key!r}")
    _need(isinstance(doc["meta"].get("version"), str), "meta.version must be a string")
    nodes: dict[int, dict] = {}

    def walk(node: dict) -> None:
        for k in ("uuid", "name", "type", "enabled", "zsort", "transform", "children"):
            _need(k in node, f"node {node.get('name')!r}: lacks {k!r}")
        _need(node["uuid"] not in nodes, f"node uuid {node['uuid']} used twice")
        nodes[node["uuid"]] = node
        if node["type"] == "Part":
            m = node["mesh"]
            nv = len(m["verts"]) // 2
            _need(len(m["verts"]) == 2 * nv and len(m["uvs"]) == 2 * nv,
                  f"part {node['name']!r}: {len(m['verts'])} vertex and {len(m['uvs'])} uv numbers")
            _need(nv <= MAX_U16_VERTICES, f"part {node['name']!r}: {nv} vertices exceed u16 indices")
            idx = m["indices"]
            _need(len(idx) % 3 == 0 and all(0 <= i < nv for i in idx),
                  f"part {node['name']!r}: triangle indices out of range")
            tex = node["textures"][0]
            _need(0 <= tex < count, f"part {node['name']!r}: texture {tex} of {count}")
            t = node.get("mask_threshold")
            _need(isinstance(t, (int, float)) and 0.0 <= t <= 1.0,
                  f"part {node['name']!r}: mask_threshold {t!r} is not a number in [0, 1]")
            _need(isinstance(node.get("masks"), list), f"part {node['name']!r}: masks is not a list")
        for c in node["children"]:
            walk(c)

    walk(doc["nodes"])
    for node in nodes.values():
        if node["type"] != "Part":
            continue
        seen = set()
        for m in node["masks"]:
            # inox2d panics drawing a mask whose source is not a drawable; Inochi2D drops it
            _need(isinstance(m, dict) and set(m) == {"source", "mode"},
                  f"part {node['name']!r}: a mask is not {{source, mode}}")
            src = nodes.get(m["source"])
            _need(src is not None and src["type"] == "Part",
                  f"part {node['name']!r}: mask source {m['source']!r} is not a Part")
            _need(m["source"] != node["uuid"], f"part {node['name']!r}: masks itself")
            _need(m["source"] not in seen, f"part {node['name']!r}: mask source {m['source']} listed twice")
            _need(m["mode"] in MASK_MODE.values(), f"part {node['name']!r}: mask mode {m['mode']!r}")
            seen.add(m["source"])
    for p in doc["param"]:
        ax0, ax1 = p["axis_points"]
        _need(all(0.0 <= a <= 1.0 for a in ax0) and ax0 == sorted(ax0),
              f"param {p['name']!r}: axis points must be sorted in [0, 1]")
        for b in p["bindings"]:
            _need(b["node"] in nodes, f"param {p['name']!r}: binding to unknown node {b['node']}")
            vals, is_set = b["values"], b["isSet"]
            _need(len(vals) == len(ax0) and all(len(r) == len(ax1) for r in vals),
                  f"param {p['name']!r}: Mismatched X value count in {b['param_name']} binding")
            _need(len(is_set) == len(ax0) and all(len(r) == len(ax1) for r in is_set),
                  f"param {p['name']!r}: isSet grid does not match the axis points")
            if b["param_name"] == "deform":
                nv = len(nodes[b["node"]]["mesh"]["verts"]) // 2
                _need(all(len(c) == nv and all(len(d) == 2 for d in c) for r in vals for c in r),
                      f"param {p['name']!r}: deform values are not one [dx, dy] per vertex")
    parts = [c for c in doc["nodes"]["children"] if c["type"] == "Part"]
    return Puppet(doc, textures, parts)


def export_inochi2d(rig: Rig, path: str | Path, force: bool = False, name: str | None = None) -> Path:
    """Write ``path`` (an .inp file) atomically."""
    path = check_output(path, force)
    data = inp_bytes(rig, name or path.stem)
    read_inp(data)
    return write_file(path, data, overwrite=force)
