"""Write a Rig as a Cubism ``.moc3`` (format version 1, the Cubism 3.0 layout).

py-moc3 is the byte layer (section order, alignment, header, offset table); this module
fills its sections from the exact structure of :mod:`bunraku.export.plan`. py-moc3's
labels that are swapped (``docs/moc3.md``) are written by meaning:
``art_mesh.position_index_counts`` gets the vertex count, ``art_mesh.vertex_counts`` the
triangle-index count, ``draw_order_group.min_draw_orders`` the maximum and
``max_draw_orders`` the minimum.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from moc3 import CountIdx, Moc3, MocVersion

from bunraku.errors import UserError
from bunraku.export.checks import (
    MAX_FLOAT32_PX,
    canvas_size,
    require_float32_parameters,
    require_opacity_tracks,
    require_reach,
    require_text,
    require_u16_meshes,
)
from bunraku.export.plan import Binding, LayerPlan, cu_scale, plan
from bunraku.rig.model import BLEND_MODES, Rig

#: moc3 ids are fixed 64-byte fields holding a NUL-terminated string.
MAX_ID_BYTES = 63
#: Art-mesh flag bit 2: double-sided (set on nearly every mesh of Live2D's samples). Bits
#: 0-1 hold the blend mode, 0 normal, 1 additive, 2 multiply: ``BLEND_MODES``' order.
FLAG_DOUBLE_SIDED = 1 << 2
#: Art-mesh flag bit 3: the mesh is drawn outside its masks (``Layer.mask_inverted``).
FLAG_INVERTED_MASK = 1 << 3

#: The Core snaps a parameter value to a key closer than 10**-decimal_places (measured:
#: with the Editor's usual 3, a value 0.0009 from a key is evaluated at the key, 1.3 px
#: off on a real rig with keys 0.05 apart). More places make the snap negligible, but
#: the Core works with value * 10**places in float32: once that passes 2**23, a value
#: equal to the last key counts as beyond it and the mesh disappears (measured at 60
#: with 6 places). So: as many places as float32 allows, at most MAX_DECIMAL_PLACES.
MAX_DECIMAL_PLACES = 6


def decimal_places(lo: float, hi: float) -> int:
    """Decimal places for a parameter with range [lo, hi] (see MAX_DECIMAL_PLACES)."""
    big = max(abs(lo), abs(hi), 1e-6)
    return int(max(0, min(MAX_DECIMAL_PLACES, math.floor(math.log10(2.0**23 / big)))))


_ID_OK = re.compile(r"^[A-Za-z0-9_.\-]+$")


@dataclass
class MocIds:
    """The ids written for rig objects: art mesh per layer, part names -> part ids."""

    art_meshes: list[str]
    parts: list[str]
    part_names: list[str]
    layer_part: list[int]


def _sanitize(text: str, prefix: str, taken: set[str]) -> str:
    """An ASCII id of at most MAX_ID_BYTES, unique in ``taken``."""
    if _ID_OK.match(text) and len(text.encode()) <= MAX_ID_BYTES:
        base = text
    else:
        base = prefix + re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_")[: MAX_ID_BYTES - 12]
        if base == prefix:
            base = prefix + "x"
    out, k = base, 1
    while out in taken:
        k += 1
        out = f"{base[: MAX_ID_BYTES - 6]}_{k}"
    taken.add(out)
    return out


def moc_ids(rig: Rig) -> MocIds:
    """Deterministic Cubism ids: layer ids as they are when valid, parts named after
    ``Layer.part`` (or the layer's taxonomy class when a layer has none)."""
    taken: set[str] = set()
    meshes = [_sanitize(l.id, "ArtMesh_", taken) for l in rig.layers]
    names: list[str] = []
    layer_part = []
    for l in rig.layers:
        name = l.part or l.cls.split("/")[0]
        if name not in names:
            names.append(name)
        layer_part.append(names.index(name))
    ptaken: set[str] = set()
    parts = [_sanitize("Part" + n[:1].upper() + n[1:], "Part_", ptaken) for n in names]
    return MocIds(meshes, parts, names, layer_part)


class _Bindings:
    """Parameter bindings (one per (parameter, key list)) and keyform bindings (one per
    distinct tuple of parameter bindings; #0 is the empty one)."""

    def __init__(self, param_ids: list[str]):
        self.param_index = {p: i for i, p in enumerate(param_ids)}
        self.pbind: dict[tuple[int, bytes], np.ndarray] = {}
        self.bands: list[tuple[tuple[int, bytes], ...]] = [()]
        self._band_index: dict[tuple, int] = {(): 0}

    def band(self, bindings: list[Binding]) -> int:
        key = tuple(
            (self.param_index[b.parameter], np.asarray(b.keys, np.float32).tobytes())
            for b in bindings
        )
        for (pi, kb), b in zip(key, bindings):
            self.pbind.setdefault((pi, kb), np.asarray(b.keys, np.float32))
        if key not in self._band_index:
            self._band_index[key] = len(self.bands)
            self.bands.append(key)
        return self._band_index[key]


def require_distinct_keys(rig: Rig) -> None:
    """Keys of a track must lie at least 10**-decimal_places apart: the Core evaluates a
    value that close to a key at that key, so the nearer key's pose would be lost."""
    places = {p.id: decimal_places(p.min, p.max) for p in rig.parameters}
    for t in rig.tracks:
        gap = np.diff(t.keys.astype(np.float64))
        step = 10.0 ** -places[t.parameter]
        if gap.size and gap.min() < step:
            i = int(np.argmin(gap))
            raise UserError(
                f"layer {t.layer!r}, parameter {t.parameter!r}: keys {float(t.keys[i]):g} and "
                f"{float(t.keys[i + 1]):g} are closer than {step:g}, which the Cubism Core "
                "cannot tell apart"
            )


def check_rig(rig: Rig) -> None:
    """Raise UserError (one line, naming the layer or parameter) for anything in a valid
    rig that a .moc3 cannot hold, so that no user input reaches ``validate_moc3``."""
    require_u16_meshes(rig, "the moc3 limit")
    require_text(rig)
    canvas_size(rig, "Cubism", MAX_FLOAT32_PX)
    require_float32_parameters(rig, "Cubism")
    require_opacity_tracks(rig, "Cubism")
    require_distinct_keys(rig)
    for p in rig.parameters:
        # ids are NUL-terminated fixed fields: a NUL would cut the id short
        if not p.id or len(p.id.encode()) > MAX_ID_BYTES or "\0" in p.id:
            raise UserError(f"parameter {p.id!r}: Cubism ids are 1 to {MAX_ID_BYTES} bytes, no NUL")
    for l in rig.layers:
        if l.mesh.vertex_count < 3 or l.mesh.triangle_count < 1:
            raise UserError(
                f"layer {l.id!r}: mesh has {l.mesh.vertex_count} vertices and "
                f"{l.mesh.triangle_count} triangles; a Cubism art mesh needs 3 and 1 at least"
            )
    require_reach(rig, "Cubism")


def build_moc3(rig: Rig, texture_index: list[int], atlas_uvs: list[np.ndarray],
               plans: list[LayerPlan] | None = None) -> bytes:
    """The .moc3 bytes of ``rig``; UserError for a rig a .moc3 cannot hold (check_rig).

    texture_index: per layer, which atlas its texture lives in.
    atlas_uvs: per layer (N, 2) UVs into that atlas, image space (v down).
    """
    check_rig(rig)
    plans = plans if plans is not None else plan(rig)
    ids = moc_ids(rig)
    ppu, (ox, oy), _ = cu_scale(rig)
    param_ids = [p.id for p in rig.parameters]
    bind = _Bindings(param_ids)

    moc = Moc3()
    moc.header.version = MocVersion.V3_00
    c = moc.canvas
    c.pixels_per_unit, c.origin_x, c.origin_y = ppu, ox, oy
    c.canvas_width, c.canvas_height, c.canvas_flag = float(rig.canvas.width), float(rig.canvas.height), 0

    positions: list[np.ndarray] = []
    npos = 0

    def add_positions(arr: np.ndarray) -> int:
        nonlocal npos
        flat = np.asarray(arr, np.float32).reshape(-1)
        positions.append(flat)
        start = npos
        npos += flat.size
        return start

    # Deformers: per layer its warp chain, outermost first so parents precede children.
    d_ids, d_band, d_part, d_parent, d_spec = [], [], [], [], []
    w_band, w_kbegin, w_kcount, w_vcount, w_rows, w_cols = [], [], [], [], [], []
    wk_opacity, wk_pos = [], []
    innermost: list[int] = []
    for lp in plans:
        li = lp.layer_index
        parent = -1
        for depth, w in enumerate(lp.warps):
            band = bind.band([w.binding])
            d_ids.append(f"W_{ids.art_meshes[li]}"[: MAX_ID_BYTES - 4] + f"_{depth:02d}")
            d_band.append(band)
            d_part.append(ids.layer_part[li])
            d_parent.append(parent)
            d_spec.append(len(w_band))
            w_band.append(band)
            w_kbegin.append(len(wk_opacity))
            w_kcount.append(w.nodes.shape[0])
            w_vcount.append(w.nodes.shape[1])
            w_rows.append(w.rows)
            w_cols.append(w.cols)
            for k in range(w.nodes.shape[0]):
                wk_opacity.append(1.0)
                wk_pos.append(add_positions(w.nodes[k]))
            parent = len(d_ids) - 1
        innermost.append(parent)
    if len(set(d_ids)) != len(d_ids):
        raise UserError("rig: deformer ids collide after shortening; shorten the layer ids")

    # Art meshes.
    m_band, m_kbegin, m_kcount = [], [], []
    mk_opacity, mk_draw, mk_pos = [], [], []
    uv_begin, uv_all, idx_begin, idx_all, n_verts, n_idx = [], [], [], [], [], []
    nuv = nidx = 0
    for lp in plans:
        li = lp.layer_index
        mp = lp.mesh
        m_band.append(bind.band(mp.bindings))
        m_kbegin.append(len(mk_opacity))
        m_kcount.append(mp.positions.shape[0])
        for k in range(mp.positions.shape[0]):
            mk_opacity.append(float(mp.opacity[k]))
            mk_draw.append(float(mp.draw_order[k]))
            mk_pos.append(add_positions(mp.positions[k]))
        mesh = rig.layers[li].mesh
        uv = np.asarray(atlas_uvs[li], np.float32).reshape(-1)
        uv_begin.append(nuv)
        uv_all.append(uv)
        nuv += uv.size
        tri = mesh.triangles.reshape(-1).astype(np.int64)
        idx_begin.append(nidx)
        idx_all.append(tri)
        nidx += tri.size
        n_verts.append(mesh.vertex_count)
        n_idx.append(int(tri.size))

    # Parameter bindings grouped by parameter, in parameter order (the Core expects each
    # parameter to own a contiguous run).
    pb_keys = sorted(bind.pbind)
    pb_index = {k: i for i, k in enumerate(pb_keys)}
    keys_begin, keys_count, keys_all = [], [], []
    nkeys = 0
    for k in pb_keys:
        arr = bind.pbind[k]
        keys_begin.append(nkeys)
        keys_count.append(int(arr.size))
        keys_all.append(arr)
        nkeys += arr.size
    p_begin, p_count = [], []
    for pi in range(len(param_ids)):
        own = [i for i, k in enumerate(pb_keys) if k[0] == pi]
        p_begin.append(own[0] if own else -1)
        p_count.append(len(own))
    band_begin, band_count, band_idx = [], [], []
    for b in bind.bands:
        band_begin.append(len(band_idx))
        band_count.append(len(b))
        band_idx.extend(pb_index[k] for k in b)

    n_parts, n_meshes = len(ids.parts), len(rig.layers)
    n_def = len(d_ids)
    s = moc._sections
    s["part.ids"] = ids.parts
    s["part.keyform_binding_band_indices"] = [0] * n_parts
    s["part.keyform_begin_indices"] = list(range(n_parts))
    s["part.keyform_counts"] = [1] * n_parts
    s["part.visibles"] = [True] * n_parts
    s["part.enables"] = [True] * n_parts
    s["part.parent_part_indices"] = [-1] * n_parts
    s["part_keyform.draw_orders"] = [500.0] * n_parts

    s["deformer.ids"] = d_ids
    s["deformer.keyform_binding_band_indices"] = d_band
    s["deformer.visibles"] = [True] * n_def
    s["deformer.enables"] = [True] * n_def
    s["deformer.parent_part_indices"] = d_part
    s["deformer.parent_deformer_indices"] = d_parent
    s["deformer.types"] = [0] * n_def
    s["deformer.specific_indices"] = d_spec
    s["warp_deformer.keyform_binding_band_indices"] = w_band
    s["warp_deformer.keyform_begin_indices"] = w_kbegin
    s["warp_deformer.keyform_counts"] = w_kcount
    s["warp_deformer.vertex_counts"] = w_vcount
    s["warp_deformer.rows"] = w_rows
    s["warp_deformer.cols"] = w_cols
    s["warp_deformer_keyform.opacities"] = wk_opacity
    s["warp_deformer_keyform.keyform_position_begin_indices"] = wk_pos

    s["art_mesh.ids"] = ids.art_meshes
    s["art_mesh.keyform_binding_band_indices"] = m_band
    s["art_mesh.keyform_begin_indices"] = m_kbegin
    s["art_mesh.keyform_counts"] = m_kcount
    s["art_mesh.visibles"] = [True] * n_meshes
    s["art_mesh.enables"] = [True] * n_meshes
    s["art_mesh.parent_part_indices"] = ids.layer_part
    s["art_mesh.parent_deformer_indices"] = innermost
    s["art_mesh.texture_indices"] = [int(t) for t in texture_index]
    s["art_mesh.drawable_flags"] = [
        FLAG_DOUBLE_SIDED | BLEND_MODES.index(l.blend) | (FLAG_INVERTED_MASK if l.mask_inverted else 0)
        for l in rig.layers
    ]
    s["art_mesh.position_index_counts"] = n_verts  # py-moc3 label swap: vertex counts
    s["art_mesh.uv_begin_indices"] = uv_begin
    s["art_mesh.position_index_begin_indices"] = idx_begin
    s["art_mesh.vertex_counts"] = n_idx  # py-moc3 label swap: triangle-index counts
    # art meshes are the rig's layers in order, so a mask is its layer's index
    mask_begin, mask_count, mask_all = [], [], []
    for ms in rig.mask_indices():
        mask_begin.append(len(mask_all) if ms else 0)
        mask_count.append(len(ms))
        mask_all.extend(ms)
    s["art_mesh.mask_begin_indices"] = mask_begin
    s["art_mesh.mask_counts"] = mask_count
    s["drawable_mask.art_mesh_indices"] = mask_all
    s["art_mesh_keyform.opacities"] = mk_opacity
    s["art_mesh_keyform.draw_orders"] = mk_draw
    s["art_mesh_keyform.keyform_position_begin_indices"] = mk_pos

    s["parameter.ids"] = param_ids
    s["parameter.max_values"] = [float(p.max) for p in rig.parameters]
    s["parameter.min_values"] = [float(p.min) for p in rig.parameters]
    s["parameter.default_values"] = [float(p.default) for p in rig.parameters]
    s["parameter.repeats"] = [False] * len(param_ids)
    s["parameter.decimal_places"] = [decimal_places(p.min, p.max) for p in rig.parameters]
    s["parameter.keyform_binding_begin_indices"] = p_begin
    s["parameter.keyform_binding_counts"] = p_count

    s["keyform_position.xys"] = np.concatenate(positions).tolist() if positions else []
    s["keyform_binding_index.indices"] = band_idx
    s["keyform_binding_band.begin_indices"] = band_begin
    s["keyform_binding_band.counts"] = band_count
    s["keyform_binding.keys_begin_indices"] = keys_begin
    s["keyform_binding.keys_counts"] = keys_count
    s["keys.values"] = np.concatenate(keys_all).astype(np.float64).tolist() if keys_all else []
    s["uv.xys"] = np.concatenate(uv_all).astype(np.float64).tolist()
    idx = np.concatenate(idx_all) if idx_all else np.zeros(0, np.int64)
    # py-moc3 packs indices as signed i16; the Core reads them unsigned.
    s["position_index.indices"] = np.where(idx > 32767, idx - 65536, idx).astype(int).tolist()

    # The range covers the keyform draw orders as stored (float32) too: a large one can
    # round up past an integer (1617823.9 is stored as 1617824.0).
    draw = np.asarray(mk_draw)
    stored = draw.astype(np.float32).astype(np.float64)
    s["draw_order_group.object_begin_indices"] = [0]
    s["draw_order_group.object_counts"] = [n_meshes]
    s["draw_order_group.object_total_counts"] = [n_meshes]
    s["draw_order_group.min_draw_orders"] = [int(np.floor(max(draw.max(), stored.max())))]  # label swap: max
    s["draw_order_group.max_draw_orders"] = [int(np.floor(min(draw.min(), stored.min())))]  # label swap: min
    s["draw_order_group_object.types"] = [0] * n_meshes
    s["draw_order_group_object.indices"] = list(range(n_meshes))
    s["draw_order_group_object.group_indices"] = [-1] * n_meshes

    counts = [0] * 23
    counts[CountIdx.PARTS] = n_parts
    counts[CountIdx.DEFORMERS] = n_def
    counts[CountIdx.WARP_DEFORMERS] = len(w_band)
    counts[CountIdx.ROTATION_DEFORMERS] = 0
    counts[CountIdx.ART_MESHES] = n_meshes
    counts[CountIdx.PARAMETERS] = len(param_ids)
    counts[CountIdx.PART_KEYFORMS] = n_parts
    counts[CountIdx.WARP_DEFORMER_KEYFORMS] = len(wk_opacity)
    counts[CountIdx.ROTATION_DEFORMER_KEYFORMS] = 0
    counts[CountIdx.ART_MESH_KEYFORMS] = len(mk_opacity)
    counts[CountIdx.KEYFORM_POSITIONS] = npos
    counts[CountIdx.KEYFORM_BINDING_INDICES] = len(band_idx)
    counts[CountIdx.KEYFORM_BINDING_BANDS] = len(bind.bands)
    counts[CountIdx.KEYFORM_BINDINGS] = len(pb_keys)
    counts[CountIdx.KEYS] = nkeys
    counts[CountIdx.UVS] = nuv
    counts[CountIdx.POSITION_INDICES] = nidx
    counts[CountIdx.DRAWABLE_MASKS] = len(mask_all)
    counts[CountIdx.DRAW_ORDER_GROUPS] = 1
    counts[CountIdx.DRAW_ORDER_GROUP_OBJECTS] = n_meshes
    moc.counts = counts
    return moc.to_bytes()
