"""The paper's structure-preserving augmentations (App. B "Data augmentation") and its
merging of layers by the part hierarchy, on Rigs. All are pure: a new Rig comes back,
the input is left alone; the random ones take a seed and are deterministic.

* :func:`mirror` — a left-right mirror: x flips in the shared frame, textures flip,
  ``_l`` / ``_r`` subclasses swap, parameters in ``MIRROR_SWAPS`` swap ids and those in
  ``MIRROR_NEGATES`` change sign (their keys and ranges negate, key order reverses).
* :func:`recolor` — colour / texture replacement: RGB changes, alpha, meshes, offsets,
  boxes and every track are kept bit for bit.
* :func:`motion_values` — motion replacement: parameter states taken from real motion
  curves (``.mtn`` / ``.motion3.json``, any character's), restricted to and clamped into
  the rig's parameters: intermediate values and combinations the keyposes lack.
* :func:`merge_layers` — merge layers that are adjacent in draw order, closest in the
  part hierarchy first, until a target layer count; draw order is kept.
"""

from __future__ import annotations

import copy
import dataclasses

import cv2
import numpy as np

from bunraku.corpus.motion import Motion
from bunraku.rig.model import Layer, Mesh, Parameter, Rig, Track
from bunraku.rig.parameters import MIRROR_NEGATES, MIRROR_SWAPS, canonical_id
from bunraku.rig.taxonomy import class_of, mirror_subclass

# ------------------------------------------------------------------ mirror


def mirror_parameter_id(pid: str) -> tuple[str, bool]:
    """(id after the mirror, whether its sign flips)."""
    cid = canonical_id(pid)
    return MIRROR_SWAPS.get(cid, cid), cid in MIRROR_NEGATES


def mirror(rig: Rig) -> Rig:
    """The character mirrored left-right (see the module docstring)."""
    W = rig.canvas.width
    layers = []
    for l in rig.layers:
        x, y, w, h = l.box
        v = l.mesh.vertices.copy()
        v[:, 0] = -v[:, 0]
        uv = l.mesh.uvs.copy()
        uv[:, 0] = 1.0 - uv[:, 0]
        layers.append(
            dataclasses.replace(l, cls=mirror_subclass(l.cls), texture=l.texture[:, ::-1].copy(),
                                box=(W - x - w, y, w, h), mesh=Mesh(v, l.mesh.triangles.copy(), uv))
        )
    params = []
    for p in rig.parameters:
        nid, neg = mirror_parameter_id(p.id)
        if neg:
            params.append(Parameter(nid, -p.max, -p.default, -p.min, p.name))
        else:
            params.append(Parameter(nid, p.min, p.default, p.max, p.name))
    # Keep the rig's parameter order (the vocabulary's) for the swapped ids.
    pos = {p.id: i for i, p in enumerate(rig.parameters)}
    params.sort(key=lambda p: pos.get(p.id, len(pos)))
    tracks = []
    for t in rig.tracks:
        nid, neg = mirror_parameter_id(t.parameter)
        offs = t.offsets.copy()
        offs[..., 0] = -offs[..., 0]
        keys, op, dr = t.keys.copy(), t.opacity, t.draw_order
        if neg:
            keys, offs = -keys[::-1], offs[::-1]
            op = None if op is None else op[::-1]
            dr = None if dr is None else dr[::-1]
        tracks.append(Track(t.layer, nid, keys, offs,
                            None if op is None else op.copy(), None if dr is None else dr.copy()))
    meta = copy.deepcopy(rig.meta)
    meta["augment"] = list(meta.get("augment", [])) + ["mirror"]
    if "source" in meta and "parameter_ids" in meta["source"]:
        meta["source"]["parameter_ids"] = {mirror_parameter_id(k)[0]: v for k, v in meta["source"]["parameter_ids"].items()}
        meta["source"]["mirrored"] = not meta["source"].get("mirrored", False)
    return Rig(copy.deepcopy(rig.canvas), layers, params, tracks, meta)


# ------------------------------------------------------------------ colour / texture


def _value_noise(h: int, w: int, rng: np.random.Generator, cells: int) -> np.ndarray:
    """Smooth noise in [0, 1], (h, w) float32: a random grid upsampled bicubically."""
    g = rng.random((cells + 1, cells + 1)).astype(np.float32)
    return np.clip(cv2.resize(g, (max(w, 1), max(h, 1)), interpolation=cv2.INTER_CUBIC), 0.0, 1.0)


def recolor(rig: Rig, seed: int, mode: str = "hue", strength: float = 1.0) -> Rig:
    """Colour replacement (``mode="hue"``: one random hue rotation and saturation scale
    per taxonomy class, so both eyes change alike) or texture replacement
    (``mode="texture"``: the art's shading times a random tinted noise pattern per class).
    Alpha, meshes, boxes and tracks are unchanged."""
    if mode not in ("hue", "texture"):
        raise ValueError(f"mode {mode!r}: expected 'hue' or 'texture'")
    rng = np.random.default_rng(seed)
    classes = sorted({class_of(l.cls) for l in rig.layers})
    hue = {c: float(rng.uniform(0, 180)) * strength for c in classes}
    sat = {c: float(rng.uniform(0.6, 1.4)) for c in classes}
    tint = {c: rng.uniform(0.25, 1.0, 3).astype(np.float32) for c in classes}
    layers = []
    for k, l in enumerate(rig.layers):
        c = class_of(l.cls)
        rgb = l.texture[..., :3]
        if mode == "hue":
            hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV).astype(np.float32)
            hsv[..., 0] = np.mod(hsv[..., 0] + hue[c], 180.0)
            hsv[..., 1] = np.clip(hsv[..., 1] * sat[c], 0, 255)
            new = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)
        else:
            lum = rgb.astype(np.float32).mean(axis=-1, keepdims=True) / 255.0
            h, w = rgb.shape[:2]
            noise = _value_noise(h, w, np.random.default_rng([seed, k]), cells=8)[..., None]
            pattern = tint[c] * (0.6 + 0.4 * noise)
            new = np.clip(np.rint(255.0 * lum * pattern / max(float(tint[c].max()), 1e-6)), 0, 255).astype(np.uint8)
        tex = np.concatenate([new, l.texture[..., 3:4]], axis=-1)
        layers.append(dataclasses.replace(l, texture=tex, mesh=copy.deepcopy(l.mesh)))
    meta = copy.deepcopy(rig.meta)
    meta["augment"] = list(meta.get("augment", [])) + [f"recolor:{mode}:{seed}"]
    return Rig(copy.deepcopy(rig.canvas), layers, copy.deepcopy(rig.parameters), copy.deepcopy(rig.tracks), meta)


# ------------------------------------------------------------------ motion replacement


def motion_values(rig: Rig, motions: list[Motion], n: int, seed: int) -> list[dict[str, float]]:
    """``n`` parameter states for ``rig`` drawn from random frames of random motions.

    Each motion curve whose (canonical) id the rig has sets that parameter, clamped to
    the rig's range; the rig's other parameters stay at default. Motions sharing no
    parameter with the rig are skipped; an empty list comes back if none is usable."""
    params = {p.id: p for p in rig.parameters}
    usable = []
    for m in motions:
        curves = {canonical_id(k): v for k, v in m.curves.items() if canonical_id(k) in params}
        if curves:
            usable.append(curves)
    if not usable:
        return []
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        curves = usable[int(rng.integers(len(usable)))]
        f = int(rng.integers(max(c.size for c in curves.values())))
        out.append({k: params[k].clamp(float(c[min(f, c.size - 1)])) for k, c in curves.items()})
    return out


# ------------------------------------------------------------------ merging


def _ancestors(meta: dict, part: str) -> list[str]:
    parent = {p["id"]: p.get("parent", "") for p in meta.get("parts", [])}
    out, seen = [], set()
    while part and part not in seen:
        seen.add(part)
        out.append(part)
        part = parent.get(part, "")
    return out


def _closeness(meta: dict, a: str, b: str) -> tuple[int, str]:
    """(depth of the deepest common part, that part); same part is deepest."""
    pa, pb = _ancestors(meta, a), _ancestors(meta, b)
    common = [p for p in pa if p in pb]
    if not common:
        return -1, ""
    return len(_ancestors(meta, common[0])), common[0]


def _mergeable(rig: Rig, a: Layer, b: Layer, tracks_of: dict) -> bool:
    if a.blend != "normal" or b.blend != "normal":
        return False
    # a clipped layer, or one that clips others, keeps its own mesh and texture
    clipping = {m for l in rig.layers for m in l.masks}
    if a.masks or b.masks or a.id in clipping or b.id in clipping:
        return False
    return not any(t.opacity is not None or t.draw_order is not None for t in tracks_of[a.id] + tracks_of[b.id])


def _premult(l: Layer) -> np.ndarray:
    t = l.texture.astype(np.float32) / 255.0
    t[..., :3] *= t[..., 3:4]
    return t * np.float32(l.opacity)


def _merge_pair(rig: Rig, a: Layer, b: Layer, part: str, tracks_of: dict) -> tuple[Layer, list[Track]]:
    """b drawn over a, as one layer at rest (textures at their rest position)."""
    x0 = min(a.box[0], b.box[0])
    y0 = min(a.box[1], b.box[1])
    x1 = max(a.box[0] + a.box[2], b.box[0] + b.box[2])
    y1 = max(a.box[1] + a.box[3], b.box[1] + b.box[3])
    acc = np.zeros((y1 - y0, x1 - x0, 4), np.float32)
    for l in (a, b):
        x, y, w, h = l.box
        sub = acc[y - y0 : y - y0 + h, x - x0 : x - x0 + w]
        src = _premult(l)
        sub *= 1.0 - src[..., 3:4]
        sub += src
    from bunraku.corpus.raster import unpremultiply

    tex = unpremultiply(acc)
    verts = np.concatenate([a.mesh.vertices, b.mesh.vertices])
    px = rig.canvas.to_pixels(verts)
    uvs = (px - (x0, y0)) / (x1 - x0, y1 - y0)
    tris = np.concatenate([a.mesh.triangles, b.mesh.triangles + a.mesh.vertex_count])
    area = lambda l: float((l.texture[..., 3] > 0).sum())
    cls = a.cls if area(a) >= area(b) else b.cls
    merged = Layer(b.id, b.name, cls, tex, (x0, y0, x1 - x0, y1 - y0), Mesh(verts, tris, uvs), 1.0, part)
    tracks = []
    params = sorted({t.parameter for t in tracks_of[a.id] + tracks_of[b.id]},
                    key=[p.id for p in rig.parameters].index)
    for pid in params:
        ta = next((t for t in tracks_of[a.id] if t.parameter == pid), None)
        tb = next((t for t in tracks_of[b.id] if t.parameter == pid), None)
        keys = np.unique(np.concatenate([t.keys for t in (ta, tb) if t is not None]))

        def at(t: Track | None, n: int) -> np.ndarray:
            if t is None:
                return np.zeros((keys.size, n, 2), np.float32)
            flat = t.offsets.reshape(t.keys.size, -1)
            return np.stack([np.interp(keys, t.keys, flat[:, j]) for j in range(flat.shape[1])], axis=1).reshape(
                keys.size, n, 2
            )

        tracks.append(Track(merged.id, pid, keys,
                            np.concatenate([at(ta, a.mesh.vertex_count), at(tb, b.mesh.vertex_count)], axis=1)))
    return merged, tracks


def merge_layers(rig: Rig, target: int) -> Rig:
    """Merge draw-order neighbours until at most ``target`` layers remain (or no pair can
    merge). Pairs in the deepest common part go first, then the smaller union box; pairs
    with opacity or draw-order tracks or a non-normal blend mode are not merged. The
    merged layer keeps the upper layer's id; ``meta["merged"]`` lists its members.

    Textures are composited at rest, which is exact for rigs whose layer textures sit at
    their rest position (every imported rig). Where the two meshes overlap, the merged
    texture is drawn twice; opaque art is unchanged, translucent edges darken a little."""
    if target < 1:
        raise ValueError("target must be at least 1")
    layers = list(rig.layers)
    tracks_of = {l.id: [t for t in rig.tracks if t.layer == l.id] for l in layers}
    members = {l.id: [l.id] for l in layers}
    meta = copy.deepcopy(rig.meta)
    part_of = {l.id: l.part for l in layers}
    while len(layers) > target:
        best = None
        for i in range(len(layers) - 1):
            a, b = layers[i], layers[i + 1]
            if not _mergeable(rig, a, b, tracks_of):
                continue
            depth, part = _closeness(meta, part_of[a.id], part_of[b.id])
            if a.part == b.part:
                depth, part = 10**6, a.part
            w = max(a.box[0] + a.box[2], b.box[0] + b.box[2]) - min(a.box[0], b.box[0])
            h = max(a.box[1] + a.box[3], b.box[1] + b.box[3]) - min(a.box[1], b.box[1])
            score = (-depth, w * h, i)
            if best is None or score < best[0]:
                best = (score, i, part)
        if best is None:
            break
        _, i, part = best
        a, b = layers[i], layers[i + 1]
        merged, tr = _merge_pair(rig, a, b, part, tracks_of)
        layers[i : i + 2] = [merged]
        tracks_of[merged.id] = tr
        part_of[merged.id] = part
        members[merged.id] = members.pop(a.id) + members.pop(b.id)
    tracks = [t for l in layers for t in tracks_of[l.id]]
    meta["merged"] = {k: v for k, v in members.items() if len(v) > 1}
    meta["augment"] = list(meta.get("augment", [])) + [f"merge:{target}"]
    if "source" in meta:
        # The per-layer drawable map no longer holds one drawable per layer.
        meta["source"].pop("drawable_index", None)
    return Rig(copy.deepcopy(rig.canvas), layers, copy.deepcopy(rig.parameters), tracks, meta)
