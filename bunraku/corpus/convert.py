"""Source model -> Rig (``docs/corpus-import.md``, "Conversion").

Each visible drawable becomes a layer with the drawable's id. Frames:

* the rig's mesh vertices are the drawable's rest vertices in the shared frame of the
  *source* canvas: ``v = (p - (W_s/2, H_s/2)) / (max(W_s, H_s)/2)``; the rig canvas is the
  source canvas scaled by ``scale`` (at most ``max_size`` px on the longer side), which
  leaves frame units unchanged;
* the layer texture is the drawable's atlas region drawn into rig-canvas pixels at the
  rest pose, cropped to the rest mesh's box plus a 2-px transparent margin; the layer UVs
  are the rest vertices in that box;
* clipping masks stay live: ``Layer.masks`` names the mask drawables' layers (a mask
  drawable hidden at rest becomes a layer of opacity 0, since Cubism clips with it all
  the same); only a mask drawable that cannot be a layer is baked into alpha at rest;
* a drawable hidden at rest that a key shows is a layer of opacity 0 too, its texture
  drawn at the key state that shows it most (its rest mesh may be collapsed to a point).

Tracks: for every parameter of the vocabulary (the paper's 24 by default) that the model
has (Cubism 2 ids mapped to Cubism 3 ids), keys at the model's own keyform values inside
its range plus the default (min/default/max when no keyform names the parameter);
offsets = vertices at the key minus rest with all other parameters at their defaults;
opacity and draw-order values where they change. A layer gets a track only for the
parameters that move it, fade it or reorder it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from bunraku.corpus.raster import Atlas, unpremultiply, warp
from bunraku.corpus.source import SourceError, SourceModel, State, load_atlas
from bunraku.corpus.taxonomy_rules import classify
from bunraku.rig.model import BLEND_MODES, Canvas, Layer, Mesh, Parameter, Rig, Track
from bunraku.rig.parameters import VOCAB_8, VOCAB_24, canonical_id

MARGIN_PX = 2
#: A track is kept when some vertex moves more than this (source canvas pixels).
MOVE_EPS_PX = 1e-4
#: Opacity at or below this counts as hidden (one 8-bit step).
HIDDEN_OPACITY = 1.0 / 255.0
#: Layer textures are drawn only inside the rig canvas grown by this fraction of its
#: longer side on every side: a drawable's claimed extent never sizes an allocation (a
#: game model's 112,000 px background on a 6,000 px canvas asked for 30 GiB). Real
#: models reach 0.35 past the canvas (Gantzert_Felixander), so their textures are whole.
CLIP_MARGIN = 0.5


@dataclass
class ImportReport:
    name: str
    format: str
    version: str
    layers: int = 0
    vertices: int = 0
    parameters: list[str] = field(default_factory=list)
    tracks: int = 0
    dropped: dict[str, list[str]] = field(default_factory=dict)
    taxonomy: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def params8(self) -> int:
        return sum(p in VOCAB_8 for p in self.parameters)

    @property
    def params24(self) -> int:
        return sum(p in VOCAB_24 for p in self.parameters)

    def line(self) -> str:
        drop = ", ".join(f"{len(v)} {k}" for k, v in sorted(self.dropped.items()))
        return (
            f"{self.name}: {self.format} v{self.version}, {self.layers} layers, {self.vertices} vertices, "
            f"{self.params8}/8 and {self.params24}/24 parameters, {self.tracks} tracks"
            + (f"; dropped {drop}" if drop else "")
            + f" ({self.seconds:.2f} s)"
        )


def is_hit_area(drawable_id: str, hit_ids: set[str]) -> bool:
    low = drawable_id.lower()
    return drawable_id in hit_ids or low.startswith("d_ref.") or "hitarea" in low


def _lis(seq: list[int]) -> set[int]:
    """Values of one longest increasing subsequence of ``seq`` (distinct ints)."""
    tails: list[int] = []
    tail_pos: list[int] = []
    prev = [-1] * len(seq)
    for i, x in enumerate(seq):
        lo, hi = 0, len(tails)
        while lo < hi:
            mid = (lo + hi) // 2
            if tails[mid] < x:
                lo = mid + 1
            else:
                hi = mid
        prev[i] = tail_pos[lo - 1] if lo else -1
        if lo == len(tails):
            tails.append(x)
            tail_pos.append(i)
        else:
            tails[lo] = x
            tail_pos[lo] = i
    out = set()
    k = tail_pos[-1] if tail_pos else -1
    while k >= 0:
        out.add(seq[k])
        k = prev[k]
    return out


def order_values(rest_index: list[int], st: State, src_of_layer: list[int]) -> dict[int, float]:
    """Draw-order values (rig layer index -> value) at a state for the layers that move
    relative to the others; every other layer keeps its rest value (its index).

    The layers that keep their relative order are a longest increasing subsequence of the
    key order; each mover is placed in the gap after the last kept layer below it."""
    defined = [i for i in rest_index if st.vertices[src_of_layer[i]] is not None]
    if not defined:
        return {}
    key = sorted(defined, key=lambda i: (st.order[src_of_layer[i]], src_of_layer[i]))
    keep = _lis(key)
    if len(keep) == len(key):
        return {}
    out: dict[int, float] = {}
    groups: dict[int, list[int]] = {}
    last = -1
    for i in key:
        if i in keep:
            last = i
        else:
            groups.setdefault(last, []).append(i)
    for g, movers in groups.items():
        for j, i in enumerate(movers):
            out[i] = g + (j + 1) / (len(movers) + 1)
    return out


def _keys_of(p, src_keys: np.ndarray) -> np.ndarray:
    tol = 1e-6 * max(1.0, p.max - p.min)
    ks = [float(k) for k in src_keys if p.min - tol <= k <= p.max + tol]
    ks = [min(max(k, p.min), p.max) for k in ks]
    if not ks:
        ks = [p.min, p.max]
    ks.append(p.default)
    k32 = np.unique(np.asarray(ks, np.float32))
    return k32.astype(np.float64)


def clip_box(lo: np.ndarray, hi: np.ndarray, canvas: Canvas) -> tuple[tuple[int, int, int, int], tuple[bool, bool, bool, bool]]:
    """The texture box (x, y, w, h) for integer pixel corners ``lo``/``hi``, clipped to
    the canvas grown by CLIP_MARGIN of its longer side, and which sides (left, top,
    right, bottom) were cut. w or h is <= 0 when nothing of it is that close."""
    m = int(np.ceil(CLIP_MARGIN * max(canvas.width, canvas.height)))
    x0, y0 = max(int(lo[0]), -m), max(int(lo[1]), -m)
    x1, y1 = min(int(hi[0]), canvas.width + m), min(int(hi[1]), canvas.height + m)
    cut = (x0 > lo[0], y0 > lo[1], x1 < hi[0], y1 < hi[1])
    return (x0, y0, x1 - x0, y1 - y0), cut


def _clear_cut_edges(prem: np.ndarray, cut: tuple[bool, bool, bool, bool]) -> None:
    """Make the cut sides of a clipped texture transparent for MARGIN_PX, as uncut ones
    are, so sampling past the texture's edge never smears art."""
    left, top, right, bottom = cut
    if left:
        prem[:, :MARGIN_PX] = 0
    if top:
        prem[:MARGIN_PX] = 0
    if right:
        prem[:, -MARGIN_PX:] = 0
    if bottom:
        prem[-MARGIN_PX:] = 0


def _mesh_problem(d, rest: State) -> str | None:
    """Why a drawable's rest mesh cannot be drawn, or None: vertices that are not finite
    numbers, or triangles naming vertices it does not have."""
    v = rest.vertices[d.index]
    if not np.isfinite(v).all() or not np.isfinite(d.uvs).all():
        return "non-finite vertices"
    if d.uvs.shape != v.shape or d.triangles.size and (d.triangles.min() < 0 or d.triangles.max() >= v.shape[0]):
        return "invalid mesh"
    return None


def _texts(source: SourceModel, d) -> list[tuple[str, str]]:
    parts = {p.id: p for p in source.parts}
    out = [("id", d.id)]
    pid, origin = d.part, "part"
    seen = set()
    while pid and pid in parts and pid not in seen:
        seen.add(pid)
        out += [(origin, parts[pid].name), (origin, pid)]
        pid, origin = parts[pid].parent, "ancestor"
    return out


def to_rig(
    source: SourceModel,
    vocabulary: tuple[str, ...] | None = VOCAB_24,
    max_size: int = 2048,
    name: str | None = None,
) -> tuple[Rig, ImportReport]:
    """Convert a loaded source model. ``vocabulary=None`` keeps every model parameter
    (canonical ids where one exists). Returns the rig and its report."""
    t0 = time.perf_counter()
    name = name or source.path.stem.replace(".model3", "").replace(".model", "")
    rep = ImportReport(name, source.format, source.version, notes=list(source.notes))
    Ws, Hs = source.canvas
    if not (np.isfinite(Ws) and np.isfinite(Hs) and Ws > 0 and Hs > 0):
        raise SourceError(f"{source.path}: the model's canvas is {Ws!r} x {Hs!r} pixels")
    S = max(Ws, Hs) / 2.0
    centre = np.array([Ws / 2.0, Hs / 2.0])
    scale = min(1.0, max_size / max(Ws, Hs))
    canvas = Canvas(max(1, int(round(Ws * scale))), max(1, int(round(Hs * scale))))

    def frame(p: np.ndarray) -> np.ndarray:
        return (p - centre) / S

    rest = source.state()
    # Parameters of the vocabulary the model has, with the model's own ranges.
    params: list[Parameter] = []
    src_ids: list[str] = []
    for sp in source.parameters:
        cid = canonical_id(sp.id)
        if vocabulary is not None and cid not in vocabulary:
            continue
        if cid in {p.id for p in params} or not (sp.max > sp.min):
            continue
        if not np.isfinite([sp.min, sp.default, sp.max]).all():
            continue
        params.append(Parameter(cid, sp.min, min(max(sp.default, sp.min), sp.max), sp.max, sp.name))
        src_ids.append(sp.id)
    if vocabulary is not None:
        order = {pid: k for k, pid in enumerate(vocabulary)}
        pairs = sorted(zip(params, src_ids), key=lambda t: order[t[0].id])
        params, src_ids = [p for p, _ in pairs], [s for _, s in pairs]

    keys_of = [_keys_of(par, source.parameter(sid).keys) for par, sid in zip(params, src_ids)]
    states_of = [[rest if k == par.default else source.state({sid: k}) for k in keys]
                 for par, sid, keys in zip(params, src_ids, keys_of)]

    kept: list[int] = []
    for d in source.drawables:
        why = None
        if is_hit_area(d.id, source.hit_areas):
            why = "hit area"
        elif d.triangles.size == 0 or d.uvs.shape[0] == 0:
            why = "empty mesh"
        elif rest.vertices[d.index] is None or not rest.visible[d.index]:
            why = "hidden at rest"
        elif rest.opacity[d.index] <= HIDDEN_OPACITY:
            why = "hidden at rest"
        elif not (0 <= d.texture < len(source.textures)):
            why = "texture index out of range"
        else:
            why = _mesh_problem(d, rest)
        if why:
            rep.dropped.setdefault(why, []).append(d.id)
        else:
            kept.append(d.index)
    # A drawable hidden at rest is still kept, as a layer of opacity 0, when a key of a
    # parameter shows it (a closed eye drawn as its own mesh) or when it clips a kept one
    # (Cubism draws a mask from its texture alpha, whatever its opacity).
    kept_set = set(kept)
    used_as_mask = {m for i in kept for m in source.drawables[i].masks}

    def keepable(d) -> bool:
        return (rest.vertices[d.index] is not None and d.triangles.size > 0 and d.uvs.shape[0] > 0
                and not is_hit_area(d.id, source.hit_areas) and _mesh_problem(d, rest) is None
                and 0 <= d.texture < len(source.textures))

    def shown_by_a_key(i: int) -> bool:
        return any(st.visible[i] and st.opacity[i] > HIDDEN_OPACITY and st.vertices[i] is not None
                   for states in states_of for st in states)

    hidden = set(rep.dropped.get("hidden at rest", []))
    hidden_kept = {d.index for d in source.drawables
                   if d.id in hidden and keepable(d)
                   and (d.index in used_as_mask or shown_by_a_key(d.index))}
    # where a hidden layer's texture is drawn from: the state that shows it most (its rest
    # mesh may be collapsed to a point, a closed eye's is), else rest for a mask only
    shown_at: dict[int, State] = {}
    for i in hidden_kept:
        best = max((st for states in states_of for st in states if st.vertices[i] is not None
                    and np.isfinite(st.vertices[i]).all()),
                   key=lambda st: st.opacity[i] * bool(st.visible[i]), default=rest)
        shown_at[i] = best if best.opacity[i] * bool(best.visible[i]) > HIDDEN_OPACITY else rest
    if hidden_kept:
        ids = {source.drawables[m].id for m in hidden_kept}
        rep.dropped["hidden at rest"] = [i for i in rep.dropped["hidden at rest"] if i not in ids]
        if not rep.dropped["hidden at rest"]:
            del rep.dropped["hidden at rest"]
        kept += sorted(hidden_kept)
        kept_set |= hidden_kept
        rep.notes.append(f"{len(hidden_kept)} drawables hidden at rest kept at opacity 0 "
                         "(a parameter shows them or they clip others)")
    kept.sort(key=lambda i: (rest.order[i], i))

    atlases: dict[int, Atlas] = {}

    def atlas(k: int) -> Atlas:
        if k not in atlases:
            atlases[k] = Atlas(load_atlas(source.textures[k]))
        return atlases[k]

    def rig_px(p: np.ndarray) -> np.ndarray:
        return canvas.to_pixels(frame(p))

    layers: list[Layer] = []
    src_of_layer: list[int] = []
    masks_of: list[list[int]] = []
    n_baked = 0
    part_centre: dict[str, list[np.ndarray]] = {}
    for i in kept:
        part_centre.setdefault(source.drawables[i].part, []).append(rest.vertices[i].mean(axis=0))
    # Side by position: a part that spans both sides of the character (both eyes) is
    # split at its own centre, any other drawable at the character's centre (the median
    # drawable centre), so one-sided parts do not split themselves.
    g = float(np.median([c[0] for cs in part_centre.values() for c in cs])) if part_centre else 0.0
    side_ref = {}
    for part, cs in part_centre.items():
        xs = [c[0] for c in cs]
        side_ref[part] = float(np.mean(xs)) if min(xs) < g < max(xs) else g
    used_ids: set[str] = set()
    for i in kept:
        d = source.drawables[i]
        # the texture is drawn at the mesh it shows: rest, or a hidden layer's showing state
        p = rig_px(shown_at.get(i, rest).vertices[i])
        # corners as floats: a claimed extent of 1e30 px must not overflow an int
        box, cut = clip_box(np.floor(p.min(axis=0)) - MARGIN_PX, np.ceil(p.max(axis=0)) + MARGIN_PX, canvas)
        if box[2] <= 0 or box[3] <= 0:
            rep.dropped.setdefault("off canvas", []).append(d.id)
            continue
        prem = warp(atlas(d.texture), d.uvs, d.triangles, p, box)
        # masks the rig can hold clip live (Layer.masks, below); only a mask drawable that
        # cannot be a layer (no mesh, a hit area) is baked into the texture at rest
        baked = bool(d.masks) and not all(m in kept_set for m in d.masks)
        if baked:
            n_baked += 1
            cover = np.zeros(prem.shape[:2], np.float32)
            for m in d.masks:
                md = source.drawables[m]
                if (rest.vertices[m] is None or not (0 <= md.texture < len(source.textures))
                        or _mesh_problem(md, rest)):
                    continue
                a = warp(atlas(md.texture), md.uvs, md.triangles, rig_px(rest.vertices[m]), box)[..., 3]
                cover = cover + a - cover * a
            prem *= (1.0 - cover if d.inverted_mask else cover)[..., None]
        if any(cut):
            _clear_cut_edges(prem, cut)
        tex = unpremultiply(prem)
        if tex[..., 3].max() == 0 and i not in hidden_kept:
            rep.dropped.setdefault("transparent texture", []).append(d.id)
            continue
        right = bool(rest.vertices[i].mean(axis=0)[0] > side_ref[d.part])
        dec = classify(_texts(source, d), right, tex)
        counts = ["by_" + dec.by, "side_" + (dec.side_by or "none"), "colour" if dec.colour_guess else ""]
        if dec.side_by == "name":
            # how the position rule would have done where the name tells the side
            counts.append("position_agrees" if dec.subclass.endswith("_l") == right else "position_disagrees")
        for k in counts:
            if k:
                rep.taxonomy[k] = rep.taxonomy.get(k, 0) + 1
        lid = d.id
        n = 2
        while lid in used_ids:  # ids are unique in every model seen; keep it so
            lid, n = f"{d.id}#{n}", n + 1
        used_ids.add(lid)
        uvs = (p - (box[0], box[1])) / (box[2], box[3])
        layers.append(
            Layer(
                id=lid,
                name=d.id,
                cls=dec.subclass,
                texture=tex,
                box=box,
                mesh=Mesh(frame(rest.vertices[i]), d.triangles, uvs),
                opacity=0.0 if i in hidden_kept else float(rest.opacity[i]),
                part=d.part,
                blend=d.blend if d.blend in BLEND_MODES else "normal",
            )
        )
        src_of_layer.append(i)
        masks_of.append([] if baked else list(d.masks))
    layer_of_src = {s: l.id for l, s in zip(layers, src_of_layer)}
    lost = 0
    for l, ms, si in zip(layers, masks_of, src_of_layer):
        ids = [layer_of_src[m] for m in ms if m in layer_of_src and layer_of_src[m] != l.id]
        lost += len(ids) < len(ms)
        if ids:
            l.masks = tuple(dict.fromkeys(ids))
            l.mask_inverted = bool(source.drawables[si].inverted_mask)
    if lost:
        rep.notes.append(f"{lost} layers lost a clipping mask whose drawable is off the canvas or empty")
    if n_baked:
        rep.notes.append(f"{n_baked} layers have their clipping masks baked in at rest (a mask drawable "
                         "that cannot be a layer)")

    tracks: list[Track] = []
    rest_index = list(range(len(layers)))
    for par, keys, states in zip(params, keys_of, states_of):
        orders = [order_values(rest_index, st, src_of_layer) for st in states]
        for li, si in enumerate(src_of_layer):
            # a mesh the source leaves undefined (or not finite) at a key has no key there
            ok = [kk for kk, st in enumerate(states)
                  if st.vertices[si] is not None and np.isfinite(st.vertices[si]).all()]
            offs = np.stack([(states[kk].vertices[si] - rest.vertices[si]) / S for kk in ok])
            op = np.array([states[kk].opacity[si] for kk in ok])
            if si in hidden_kept:
                # a layer hidden at rest shows where the source shows its drawable (at
                # rest it is 0, not the 5e-5 some models hold: that would fade it everywhere)
                vis = np.array([bool(states[kk].visible[si]) for kk in ok])
                op = np.where(vis & (op > HIDDEN_OPACITY), op, 0.0)
            dr = np.array([orders[kk].get(li, float(li)) for kk in ok])
            moves = float(np.abs(offs).max()) * S > MOVE_EPS_PX if offs.size else False
            fades = bool(np.abs(op - layers[li].opacity).max() > 1e-6)
            reorders = bool(np.any(dr != li))
            if not (moves or fades or reorders):
                continue
            tracks.append(
                Track(
                    layer=layers[li].id,
                    parameter=par.id,
                    keys=keys[ok],
                    offsets=offs,
                    opacity=op if fades else None,
                    draw_order=dr if reorders else None,
                )
            )

    # the Cubism 5.3 colour/alpha blend types have no equation here yet: kept by name, drawn as normal
    newer = {l.id: source.drawables[s].blend for l, s in zip(layers, src_of_layer)
             if source.drawables[s].blend not in BLEND_MODES}
    meta = {
        "importer": "bunraku.corpus",
        "source": {
            "file": source.path.name,
            "format": source.format,
            "moc_version": source.version,
            "canvas": [Ws, Hs],
            "scale": scale,
            "parameter_ids": dict(zip([p.id for p in params], src_ids)),
            "drawable_index": src_of_layer,
        },
        "parts": [{"id": p.id, "name": p.name, "parent": p.parent} for p in source.parts],
        "cubism53_blends": newer,
        "dropped": rep.dropped,
    }
    if not layers:
        drop = ", ".join(f"{len(v)} {k}" for k, v in sorted(rep.dropped.items()))
        raise SourceError(f"{source.path}: no drawable gives a visible layer ({drop or 'the model has none'})")
    rig = Rig(canvas, layers, params, tracks, meta)
    rep.layers = len(layers)
    rep.vertices = sum(l.mesh.vertex_count for l in layers)
    rep.parameters = [p.id for p in params]
    rep.tracks = len(tracks)
    blended = sum(l.blend != "normal" for l in layers)
    if blended:
        rep.notes.append(f"{blended} layers blend additively or by multiplying")
    if newer:
        rep.notes.append(f"{len(newer)} layers use Cubism 5.3 blend types, drawn as normal "
                         "(kept as meta.cubism53_blends)")
    rep.seconds = time.perf_counter() - t0
    return rig, rep
