"""Check a .moc3 for every invariant the Cubism Core's consistency check lets through.

``csmHasMocConsistency`` accepts out-of-range triangle indices, keyform counts that do not
match the binding grid, unsorted keys, wrong parameter ownership, bad texture indices and
a swapped draw-order range, some of which crash ``csmUpdateModel`` later
(``docs/moc3.md``). This module reads the bytes back through py-moc3 and checks
them all; it is run on every file the exporter writes.
"""

from __future__ import annotations

import math

import numpy as np
from moc3 import SECTION_LAYOUT, CountIdx, Moc3


class MocInvalid(ValueError):
    """A moc3 breaks an invariant; the message names the section and the object."""


def _fail(msg: str) -> None:
    raise MocInvalid(msg)


def validate_moc3(data: bytes, n_textures: int | None = None) -> Moc3:
    """Raise MocInvalid at the first broken invariant; return the parsed moc."""
    if len(data) % 64:
        _fail(f"file length {len(data)} is not a multiple of 64")
    moc = Moc3.from_bytes(data)
    if moc.header.version != 1:
        _fail(f"header: version {moc.header.version}, the writer targets 1 (Cubism 3.0)")
    s, c = moc._sections, moc.counts
    for e in SECTION_LAYOUT:
        if e.elem_type == "runtime":
            continue
        if len(s.get(e.name, [])) != c[e.count_idx]:
            _fail(f"{e.name}: {len(s.get(e.name, []))} entries, count table says {c[e.count_idx]}")
    for name in ("part.ids", "deformer.ids", "art_mesh.ids", "parameter.ids"):
        ids = s[name]
        if len(set(ids)) != len(ids):
            _fail(f"{name}: duplicate id")
        for i in ids:
            if not i or len(i.encode()) > 63:
                _fail(f"{name}: id {i!r} is empty or longer than 63 bytes")
    floats = ("keyform_position.xys", "uv.xys", "keys.values", "art_mesh_keyform.opacities",
              "art_mesh_keyform.draw_orders", "warp_deformer_keyform.opacities",
              "parameter.min_values", "parameter.max_values", "parameter.default_values")
    for name in floats:
        if not np.isfinite(np.asarray(s[name], np.float64)).all():
            _fail(f"{name}: non-finite number")

    # Parameter bindings: sorted keys, owned by exactly one parameter, contiguous runs.
    nb = c[CountIdx.KEYFORM_BINDINGS]
    keys = np.asarray(s["keys.values"], np.float64)
    kb, kc = s["keyform_binding.keys_begin_indices"], s["keyform_binding.keys_counts"]
    binding_keys = []
    for b in range(nb):
        if kc[b] < 1 or kb[b] < 0 or kb[b] + kc[b] > keys.size:
            _fail(f"keyform_binding[{b}]: keys slice {kb[b]}+{kc[b]} outside keys ({keys.size})")
        k = keys[kb[b] : kb[b] + kc[b]]
        if np.any(np.diff(k) <= 0):
            _fail(f"keyform_binding[{b}]: keys {k.tolist()} are not strictly increasing")
        binding_keys.append(k)
    owner = [-1] * nb
    pmin, pmax, pdef = s["parameter.min_values"], s["parameter.max_values"], s["parameter.default_values"]
    for p, (pb, pc) in enumerate(zip(s["parameter.keyform_binding_begin_indices"],
                                     s["parameter.keyform_binding_counts"])):
        pid = s["parameter.ids"][p]
        if not pmin[p] <= pdef[p] <= pmax[p] or pmin[p] == pmax[p]:
            _fail(f"parameter {pid!r}: need min <= default <= max and min < max")
        if pc == 0:
            continue
        if pb < 0 or pb + pc > nb:
            _fail(f"parameter {pid!r}: binding run {pb}+{pc} outside {nb} bindings")
        for b in range(pb, pb + pc):
            if owner[b] != -1:
                _fail(f"keyform_binding[{b}]: owned by two parameters")
            owner[b] = p
    if -1 in owner:
        _fail(f"keyform_binding[{owner.index(-1)}]: owned by no parameter")

    # Keyform binding bands: in range, at most one binding per parameter.
    bb, bc = s["keyform_binding_band.begin_indices"], s["keyform_binding_band.counts"]
    bidx = s["keyform_binding_index.indices"]
    grid = []
    for i in range(c[CountIdx.KEYFORM_BINDING_BANDS]):
        if bc[i] < 0 or bb[i] < 0 or bb[i] + bc[i] > len(bidx):
            _fail(f"keyform_binding_band[{i}]: slice {bb[i]}+{bc[i]} outside the index list")
        members = bidx[bb[i] : bb[i] + bc[i]]
        if any(m < 0 or m >= nb for m in members):
            _fail(f"keyform_binding_band[{i}]: binding index out of range")
        if len({owner[m] for m in members}) != len(members):
            _fail(f"keyform_binding_band[{i}]: binds one parameter twice")
        grid.append(math.prod(len(binding_keys[m]) for m in members))

    def keyforms(kind: str, i: int, band: int, begin: int, count: int, total: int) -> None:
        if not 0 <= band < len(grid):
            _fail(f"{kind}[{i}]: keyform binding band {band} out of range")
        if count != grid[band]:
            _fail(f"{kind}[{i}]: {count} keyforms, its bindings' grid has {grid[band]}")
        if begin < 0 or begin + count > total:
            _fail(f"{kind}[{i}]: keyforms {begin}+{count} outside {total}")

    npos = c[CountIdx.KEYFORM_POSITIONS]
    xys = np.asarray(s["keyform_position.xys"], np.float64)

    def positions(where: str, p0: int, nv: int, in_warp: bool, outside: str) -> None:
        """A keyform's 2·nv coordinates lie in the position list and, under a warp
        (whose children are stored in its unit square), inside [0, 1]."""
        if p0 < 0 or p0 + 2 * nv > npos:
            _fail(f"{where}: positions outside the position list")
        if in_warp:
            pts = xys[p0 : p0 + 2 * nv]
            if pts.min() < 0 or pts.max() > 1:
                _fail(f"{where}: {outside}")
    n_parts = c[CountIdx.PARTS]
    for i in range(n_parts):
        keyforms("part", i, s["part.keyform_binding_band_indices"][i], s["part.keyform_begin_indices"][i],
                 s["part.keyform_counts"][i], c[CountIdx.PART_KEYFORMS])
        pp = s["part.parent_part_indices"][i]
        if not -1 <= pp < i:
            _fail(f"part[{i}]: parent part {pp} is not an earlier part")

    # Deformers: parents first, specific data in range, warp grids consistent.
    types, spec = s["deformer.types"], s["deformer.specific_indices"]
    for d in range(c[CountIdx.DEFORMERS]):
        pd, pp = s["deformer.parent_deformer_indices"][d], s["deformer.parent_part_indices"][d]
        if not -1 <= pd < d:
            _fail(f"deformer[{d}]: parent deformer {pd} is not an earlier deformer")
        if not -1 <= pp < n_parts:
            _fail(f"deformer[{d}]: parent part {pp} out of range")
        if types[d] != 0:
            _fail(f"deformer[{d}]: type {types[d]}; the writer only emits warp deformers")
        w = spec[d]
        if not 0 <= w < c[CountIdx.WARP_DEFORMERS]:
            _fail(f"deformer[{d}]: warp index {w} out of range")
        if s["deformer.keyform_binding_band_indices"][d] != s["warp_deformer.keyform_binding_band_indices"][w]:
            _fail(f"deformer[{d}]: keyform binding differs from its warp's")
        rows, cols, nv = s["warp_deformer.rows"][w], s["warp_deformer.cols"][w], s["warp_deformer.vertex_counts"][w]
        if rows < 1 or cols < 1 or nv != (rows + 1) * (cols + 1):
            _fail(f"warp_deformer[{w}]: {nv} grid points for {rows}x{cols} cells")
        kb0, kn = s["warp_deformer.keyform_begin_indices"][w], s["warp_deformer.keyform_counts"][w]
        keyforms("warp_deformer", w, s["warp_deformer.keyform_binding_band_indices"][w], kb0, kn,
                 c[CountIdx.WARP_DEFORMER_KEYFORMS])
        for k in range(kb0, kb0 + kn):
            positions(f"warp_deformer[{w}] keyform {k - kb0}",
                      s["warp_deformer_keyform.keyform_position_begin_indices"][k], nv, pd >= 0,
                      "grid leaves its parent warp's [0,1] square")

    # Art meshes: triangles, UVs, textures, keyforms, positions inside a parent warp.
    nuv = c[CountIdx.UVS]
    uv = np.asarray(s["uv.xys"], np.float64)
    idx = np.asarray(s["position_index.indices"], np.int64) & 0xFFFF
    n_meshes = c[CountIdx.ART_MESHES]
    draw = np.asarray(s["art_mesh_keyform.draw_orders"], np.float64)
    for i in range(n_meshes):
        aid = s["art_mesh.ids"][i]
        nv = s["art_mesh.position_index_counts"][i]  # py-moc3 label swap: vertex count
        ni = s["art_mesh.vertex_counts"][i]  # py-moc3 label swap: index count
        if nv < 3 or ni < 3 or ni % 3:
            _fail(f"art mesh {aid!r}: {nv} vertices, {ni} triangle indices")
        ib = s["art_mesh.position_index_begin_indices"][i]
        if ib < 0 or ib + ni > idx.size:
            _fail(f"art mesh {aid!r}: triangle indices outside the index list")
        tri = idx[ib : ib + ni]
        if tri.max() >= nv:
            _fail(f"art mesh {aid!r}: triangle index {int(tri.max())} >= vertex count {nv}")
        ub = s["art_mesh.uv_begin_indices"][i]
        if ub < 0 or ub + 2 * nv > nuv:
            _fail(f"art mesh {aid!r}: UVs outside the UV list")
        u = uv[ub : ub + 2 * nv]
        if u.min() < 0 or u.max() > 1:
            _fail(f"art mesh {aid!r}: UV outside [0, 1]")
        t = s["art_mesh.texture_indices"][i]
        if t < 0 or (n_textures is not None and t >= n_textures):
            _fail(f"art mesh {aid!r}: texture index {t} with {n_textures} textures")
        pp, pd = s["art_mesh.parent_part_indices"][i], s["art_mesh.parent_deformer_indices"][i]
        if not 0 <= pp < n_parts:
            _fail(f"art mesh {aid!r}: parent part {pp} out of range")
        if not -1 <= pd < c[CountIdx.DEFORMERS]:
            _fail(f"art mesh {aid!r}: parent deformer {pd} out of range")
        mb, mn = s["art_mesh.keyform_begin_indices"][i], s["art_mesh.keyform_counts"][i]
        keyforms(f"art mesh {aid!r}", i, s["art_mesh.keyform_binding_band_indices"][i], mb, mn,
                 c[CountIdx.ART_MESH_KEYFORMS])
        for k in range(mb, mb + mn):
            op = s["art_mesh_keyform.opacities"][k]
            if not 0.0 <= op <= 1.0:
                _fail(f"art mesh {aid!r} keyform {k - mb}: opacity {op} outside [0, 1]")
            positions(f"art mesh {aid!r} keyform {k - mb}",
                      s["art_mesh_keyform.keyform_position_begin_indices"][k], nv, pd >= 0,
                      "vertex leaves its warp's [0,1] square")
        if s["art_mesh.mask_counts"][i]:
            mb0, mc = s["art_mesh.mask_begin_indices"][i], s["art_mesh.mask_counts"][i]
            masks = s["drawable_mask.art_mesh_indices"][mb0 : mb0 + mc]
            if len(masks) != mc or any(not 0 <= m < n_meshes for m in masks):
                _fail(f"art mesh {aid!r}: mask indices out of range")

    # Draw-order groups: every mesh once, stored [max, min] covering every keyform.
    objs = s["draw_order_group_object.indices"]
    types_o = s["draw_order_group_object.types"]
    meshes_listed = sorted(o for o, ty in zip(objs, types_o) if ty == 0)
    if meshes_listed != list(range(n_meshes)):
        _fail("draw_order_group: art meshes are not each listed exactly once")
    for g in range(c[CountIdx.DRAW_ORDER_GROUPS]):
        hi = s["draw_order_group.min_draw_orders"][g]  # py-moc3 label swap: maximum
        lo = s["draw_order_group.max_draw_orders"][g]  # py-moc3 label swap: minimum
        if lo > hi:
            _fail(f"draw_order_group[{g}]: minimum {lo} above maximum {hi} (crashes the Core)")
        if draw.size and (np.floor(draw.min()) < lo or np.floor(draw.max()) > hi):
            _fail(f"draw_order_group[{g}]: range [{lo}, {hi}] does not cover keyform draw orders "
                  f"[{draw.min()}, {draw.max()}]")
        ob, oc = s["draw_order_group.object_begin_indices"][g], s["draw_order_group.object_counts"][g]
        if ob < 0 or ob + oc > len(objs):
            _fail(f"draw_order_group[{g}]: objects outside the object list")
    return moc
