"""The exact Cubism structure of a Rig: per layer, one art mesh under a chain of
"translation-cell" warp deformers (see ``docs/export.md``).

Bunraku's runtime adds per-parameter piecewise-linear offsets; Cubism interpolates
multilinearly over keyform grids. Per layer we split the parameters that touch it:

* ``mesh_params`` are bound on the art mesh itself: its keyforms are the full grid of
  their keys holding the *sum* of their offsets (exact, but the grid is multiplicative).
  Parameters with opacity or draw-order tracks always go here.
* every other moving parameter gets one warp deformer, chained mesh -> W1 -> ... -> Wm ->
  root. A warp's grid is made of separate cells (its nodes are split in disjoint 2x2
  blocks); a cell holds vertices whose offsets under that warp's parameter are identical,
  and at every key all four nodes of a cell move by that common offset. A cell that only
  translates is an affine map with a fixed linear part, so whatever its children do
  inside it is passed through unchanged and the cell's translation is *added*: the chain
  reproduces the sum of the per-parameter offsets exactly (float32 rounding only).

Frames: ``cu`` are Cubism model units, ``(canvas px - origin) / pixels_per_unit``, x
right, y down (the moc3 storage frame). Warp children live in the parent warp's
normalised [0, 1]^2 square.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bunraku.errors import UserError
from bunraku.rig.model import Rig, Track

#: Draw-order keyform units per rig draw-order step: the Core truncates interpolated draw
#: orders to integers, so two layers whose rig orders differ by less than 1/scale tie
#: (and tie-break by rig index). Measured on imported Cubism 2 rigs: 1000 still left
#: 1 in 200 random poses with such a near-tie swapped; 10000 none. Keyform values must
#: stay well inside float32's exact integers, so very deep rigs get a smaller scale.
DRAW_ORDER_SCALE = 10000.0
MAX_DRAW_ORDER = float(2**22)
#: A warp cell is this much larger (relative, per side) than the reach of its children,
#: so no child ever lands on the cell's border because of float32 rounding.
CELL_MARGIN = 0.02
#: Most numbers the art-mesh keyform grids of one model may hold. The grid of a layer is
#: the product of the key counts of its opacity / draw-order parameters, so a small file
#: can ask for billions; planning and writing cost about 80 bytes a number. Measured: the
#: largest sample model (Gantzert_Felixander, 180 layers) needs 1.74 M numbers in all,
#: its largest mesh grid 15 keyforms.
MAX_KEYFORM_FLOATS = 2**23
#: Most parameters that may move one layer: choosing its warp chain costs about the
#: square of their number (measured: 160 on one 90-vertex layer took 14 s). The sample
#: models move a layer by at most 20.
MAX_LAYER_PARAMETERS = 64


@dataclass
class Binding:
    """One parameter's keys (its own units) as bound to one object."""

    parameter: str
    keys: np.ndarray  # (K,) float64


@dataclass
class WarpPlan:
    """One warp deformer of a layer's chain. ``nodes`` per keyform are in the parent's
    frame (cu for the outermost warp, else the parent warp's normalised square)."""

    binding: Binding
    rows: int  # grid cells, Cubism's rows / cols
    cols: int
    nodes: np.ndarray  # (K, (rows+1)*(cols+1), 2) float64


@dataclass
class MeshPlan:
    """The art mesh's keyforms over the full grid of ``bindings`` (first fastest);
    ``positions`` in the innermost warp's normalised square, or cu without warps."""

    bindings: list[Binding]
    positions: np.ndarray  # (G, N, 2) float64
    opacity: np.ndarray  # (G,)
    draw_order: np.ndarray  # (G,) Cubism draw-order units


@dataclass
class LayerPlan:
    layer_index: int
    mesh: MeshPlan
    warps: list[WarpPlan] = field(default_factory=list)  # outermost first

    def float_count(self) -> int:
        return int(self.mesh.positions.size + sum(w.nodes.size for w in self.warps))


@dataclass
class _Motion:
    keys: np.ndarray  # (K,) float64
    offsets: np.ndarray  # (K, N, 2) cu
    opacity: np.ndarray | None  # (K,) change from rest
    draw_order: np.ndarray | None  # (K,) change from rest, rig units


def cu_scale(rig: Rig) -> tuple[float, tuple[float, float], float]:
    """(pixels per unit, origin px, cu per shared-frame unit): origin at the canvas centre
    and ppu = min(W, H), as in Live2D's own samples."""
    w, h = rig.canvas.width, rig.canvas.height
    ppu = float(min(w, h))
    return ppu, (w / 2.0, h / 2.0), rig.canvas.scale / ppu


def _grid(keys_list: list[np.ndarray]) -> np.ndarray:
    """(G, m) key indices of the full grid, first parameter varying fastest."""
    if not keys_list:
        return np.zeros((1, 0), np.int64)
    axes = [np.arange(k.size) for k in keys_list]
    mesh = np.meshgrid(*axes[::-1], indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh[::-1]], axis=1)


def _labels(offsets: np.ndarray) -> np.ndarray:
    """(K, N, 2) offsets -> (N,) ids of vertices whose offsets agree at every key."""
    n = offsets.shape[1]
    rows = np.ascontiguousarray(offsets.transpose(1, 0, 2).reshape(n, -1))
    _, inv = np.unique(rows, axis=0, return_inverse=True)
    return inv.reshape(-1).astype(np.int64)


def _refine(parent: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The common refinement of two partitions given as (N,) ids; ids 0..C-1."""
    _, inv = np.unique(parent * (int(labels.max()) + 1) + labels, return_inverse=True)
    return inv.reshape(-1).astype(np.int64)


def _layout(cells: int) -> tuple[int, int]:
    """Cells arranged a (across) x b (down), as square as possible: float32 resolution
    of the normalised square is shared by ~sqrt(cells) cells per axis."""
    a = int(np.ceil(np.sqrt(cells)))
    b = int(np.ceil(cells / a))
    return a, b


def _span(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grow boxes (lo, hi) (..., 2) by CELL_MARGIN and to a minimum size."""
    size = hi - lo
    ref = max(float(np.max(size)) if size.size else 0.0, 1e-3)
    pad = CELL_MARGIN * np.maximum(size, 0.05 * ref) + 1e-4 * ref
    return lo - pad, hi + pad


def _motions(rig: Rig, li: int, to_cu: float) -> tuple[np.ndarray, float, float, dict]:
    """Rest vertices (cu) with single-key tracks folded in, rest opacity and draw-order
    change, and the layer's multi-key motions by parameter id."""
    layer = rig.layers[li]
    rest = layer.mesh.vertices.astype(np.float64) * to_cu
    opacity, order = float(layer.opacity), 0.0
    out: dict[str, _Motion] = {}
    for t in rig.tracks:
        if t.layer != layer.id:
            continue
        off = t.offsets.astype(np.float64) * to_cu
        op = None if t.opacity is None else t.opacity.astype(np.float64) - layer.opacity
        do = None if t.draw_order is None else t.draw_order.astype(np.float64) - li
        if t.keys.size == 1:  # constant: clamped interpolation of one key
            rest = rest + off[0]
            opacity += 0.0 if op is None else float(op[0])
            order += 0.0 if do is None else float(do[0])
            continue
        moves = bool(np.any(off != 0))
        if not moves and op is None and do is None:
            continue
        out[t.parameter] = _pad(
            _Motion(t.keys.astype(np.float64), off if moves else np.zeros_like(off), op, do),
            rig.parameter(t.parameter),
        )
    return rest, opacity, order, out


def _pad(m: _Motion, param) -> _Motion:
    """Extend the keys to the parameter's whole range with the end keyforms repeated.

    The runtime clamps a value beyond the first or last key to that key; the Core
    instead hides an object whose parameter lies outside its keys (measured: the mesh's
    visibility flag drops and its vertices are not updated)."""
    def grow(arr, i):
        return None if arr is None else np.insert(arr, i, arr[0 if i == 0 else -1], axis=0)

    # compared in float32, as the moc3 stores them: a range end equal to a key there (0.1
    # against float32 0.1) would otherwise become a second, equal key
    if np.float32(param.min) < m.keys[0]:
        m = _Motion(np.insert(m.keys, 0, param.min), grow(m.offsets, 0), grow(m.opacity, 0),
                    grow(m.draw_order, 0))
    if np.float32(param.max) > m.keys[-1]:
        n = m.keys.size
        m = _Motion(np.append(m.keys, param.max), grow(m.offsets, n), grow(m.opacity, n),
                    grow(m.draw_order, n))
    return m


class _Chains:
    """Partitions and float counts of warp chains (outermost first), cached per prefix."""

    def __init__(self, keys: dict[str, int], labels: dict[str, np.ndarray], n: int):
        self.keys, self.labels, self.n = keys, labels, n
        self.memo: dict[tuple, tuple[np.ndarray, int]] = {(): (np.zeros(n, np.int64), 0)}

    def get(self, chain: tuple) -> tuple[np.ndarray, int]:
        """(partition after the chain, floats of its warps): K x (2a x 2b) nodes x 2."""
        if chain not in self.memo:
            part, total = self.get(chain[:-1])
            p = chain[-1]
            nxt = _refine(part, self.labels[p])
            a, b = _layout(int(nxt.max()) + 1)
            self.memo[chain] = (nxt, total + self.keys[p] * (2 * a) * (2 * b) * 2)
        return self.memo[chain]

    def order(self, names: list[str]) -> list[str]:
        """Outermost first: greedily the parameter that keeps the partition coarsest, so
        rigid motions (one cell) sit outside and detailed ones inside."""
        chain: tuple = ()
        left = sorted(names)
        while left:
            p = min(left, key=lambda q: (int(self.get(chain + (q,))[0].max()), q))
            chain += (p,)
            left.remove(p)
        return list(chain)


def _choose(motions: dict, n: int, order_of: dict[str, int]) -> tuple[list[str], list[str]]:
    """Split parameters into (mesh-bound, warp chain outermost first), greedily moving a
    parameter from the chain onto the mesh while that lowers the float count."""
    keys = {p: int(m.keys.size) for p, m in motions.items()}
    chains = _Chains(keys, {p: _labels(m.offsets) for p, m in motions.items()}, n)
    mesh = [p for p, m in motions.items() if m.opacity is not None or m.draw_order is not None]
    chain = chains.order([p for p in motions if p not in mesh])

    def cost(mesh_set: list[str], chain_: list[str]) -> int:
        g = math.prod(keys[p] for p in mesh_set)  # Python ints: no int64 overflow
        return g * n * 2 + chains.get(tuple(chain_))[1]

    best = cost(mesh, chain)
    while chain:
        trial = [(cost(mesh + [p], [q for q in chain if q != p]), order_of[p], p) for p in chain]
        c, _, p = min(trial)
        if c >= best:
            break
        mesh.append(p)
        chain = chains.order([q for q in chain if q != p])
        best = cost(mesh, chain)
    return sorted(mesh, key=order_of.__getitem__), chain


def plan_layer(rig: Rig, li: int, to_cu: float, order_scale: float = DRAW_ORDER_SCALE,
               full_grid: bool = False) -> LayerPlan:
    """The exact structure of layer ``li`` (see module docstring). ``full_grid`` binds
    every parameter on the mesh instead (the plain structure, for comparison)."""
    rest, opacity0, order0, motions = _motions(rig, li, to_cu)
    n = rest.shape[0]
    order_of = {p.id: i for i, p in enumerate(rig.parameters)}
    if full_grid:
        mesh_names, warp_names = sorted(motions, key=order_of.__getitem__), []
    else:
        mesh_names, warp_names = _choose(motions, n, order_of) if motions else ([], [])

    # Mesh keyforms: the full grid over the mesh-bound parameters, holding sums.
    mb = [motions[p] for p in mesh_names]
    grid = _grid([mo.keys for mo in mb])
    g = grid.shape[0]
    q = np.repeat(rest[None], g, axis=0)  # (G, N, 2) cu
    opacity = np.full(g, opacity0)
    order = np.full(g, float(li) + order0)
    for j, mo in enumerate(mb):
        q += mo.offsets[grid[:, j]]
        if mo.opacity is not None:
            opacity += mo.opacity[grid[:, j]]
        if mo.draw_order is not None:
            order += mo.draw_order[grid[:, j]]
    opacity = np.clip(opacity, 0.0, 1.0)
    draw = order * order_scale

    # Reach of every vertex through the mesh grid: min / max over grid nodes, (N, 2).
    reach_lo, reach_hi = q.min(axis=0), q.max(axis=0)

    warps_in = [motions[p] for p in warp_names]  # outermost first
    m = len(warps_in)
    # Partitions, outermost first: each level refines the one outside it.
    parts: list[np.ndarray] = []
    part = np.zeros(n, np.int64)
    for w in warps_in:
        part = _refine(part, _labels(w.offsets))
        parts.append(part)

    # Cell boxes from the innermost level out (virtual cu at rest), and each cell's
    # common translation per key (cu).
    boxes: list[tuple[np.ndarray, np.ndarray]] = [None] * m  # type: ignore[list-item]
    trans: list[np.ndarray] = [None] * m  # type: ignore[list-item]
    child_lo, child_hi, child_of = reach_lo, reach_hi, np.arange(n)  # per vertex first
    for lvl in range(m - 1, -1, -1):
        cls = parts[lvl]
        ncell = int(cls.max()) + 1
        cell_of_child = cls[child_of]
        lo = np.full((ncell, 2), np.inf)
        hi = np.full((ncell, 2), -np.inf)
        np.minimum.at(lo, cell_of_child, child_lo)
        np.maximum.at(hi, cell_of_child, child_hi)
        lo, hi = _span(lo, hi)
        boxes[lvl] = (lo, hi)
        first = np.zeros(ncell, np.int64)
        first[cls[::-1]] = np.arange(n)[::-1]  # a representative vertex per cell
        t = warps_in[lvl].offsets[:, first, :]  # (K, C, 2)
        trans[lvl] = t
        # Children of the next level out: this level's cells, moving by t.
        child_lo = lo + t.min(axis=0)
        child_hi = hi + t.max(axis=0)
        child_of = first

    def norm(lvl: int, cell: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """Virtual cu points inside cells of level ``lvl`` -> that warp's square."""
        lo, hi = boxes[lvl]
        a, b = _layout(lo.shape[0])
        ci, cj = cell % a, cell // a
        cw = np.array([1.0 / (2 * a - 1), 1.0 / (2 * b - 1)])
        origin = np.stack([2 * ci, 2 * cj], axis=-1) * cw
        return origin + (pts - lo[cell]) / (hi[cell] - lo[cell]) * cw

    def scale(lvl: int, cell: np.ndarray) -> np.ndarray:
        lo, hi = boxes[lvl]
        a, b = _layout(lo.shape[0])
        cw = np.array([1.0 / (2 * a - 1), 1.0 / (2 * b - 1)])
        return cw / (hi[cell] - lo[cell])

    warps: list[WarpPlan] = []
    for lvl in range(m):
        lo, hi = boxes[lvl]
        ncell = lo.shape[0]
        a, b = _layout(ncell)
        cols, rows = 2 * a - 1, 2 * b - 1
        gx, gy = np.meshgrid(np.arange(cols + 1), np.arange(rows + 1))  # row-major, x fastest
        gx, gy = gx.reshape(-1), gy.reshape(-1)
        cell = (gx // 2) + (gy // 2) * a
        used = cell < ncell
        cell_c = np.where(used, cell, 0)
        corner = np.stack([np.where(gx % 2, hi[cell_c, 0], lo[cell_c, 0]),
                           np.where(gy % 2, hi[cell_c, 1], lo[cell_c, 1])], axis=1)
        t = trans[lvl][:, cell_c, :] * used[None, :, None]  # (K, V, 2) cu
        if lvl == 0:
            nodes = corner[None] + t
        else:
            # The parent cell of each of this level's cells, and its scale.
            first = np.zeros(ncell, np.int64)
            first[parts[lvl][::-1]] = np.arange(n)[::-1]
            up = parts[lvl - 1][first][cell_c]
            nodes = norm(lvl - 1, up, corner)[None] + t * scale(lvl - 1, up)[None]
        warps.append(WarpPlan(Binding(warp_names[lvl], warps_in[lvl].keys), rows, cols, nodes))

    if m:
        inner = parts[m - 1]
        positions = norm(m - 1, inner[None, :].repeat(g, 0), q)
    else:
        positions = q
    mesh = MeshPlan([Binding(p, motions[p].keys) for p in mesh_names], positions, opacity, draw)
    return LayerPlan(li, mesh, warps)


def _padded_keys(t: Track, param) -> int:
    """How many keys ``_pad`` gives track ``t``."""
    return int(t.keys.size + (np.float32(param.min) < t.keys[0]) + (np.float32(param.max) > t.keys[-1]))


def require_grid_budget(rig: Rig) -> None:
    """Refuse (UserError) a rig whose forced art-mesh grids (the parameters with opacity
    or draw-order tracks always bind on the mesh: the product of their key counts) would
    hold more than MAX_KEYFORM_FLOATS numbers, before any of it is allocated."""
    grids: dict[str, int] = {}
    for t in rig.tracks:
        if t.keys.size > 1 and (t.opacity is not None or t.draw_order is not None):
            grids[t.layer] = grids.get(t.layer, 1) * _padded_keys(t, rig.parameter(t.parameter))
    floats = {l.id: grids[l.id] * l.mesh.vertex_count * 2 for l in rig.layers if l.id in grids}
    if sum(floats.values()) > MAX_KEYFORM_FLOATS:
        worst = max(floats, key=floats.__getitem__)
        raise UserError(
            f"layer {worst!r}: its opacity / draw-order parameters need a {grids[worst]:,}-keyform "
            f"grid ({floats[worst]:,} numbers; {sum(floats.values()):,} in all), above the "
            f"exporter's {MAX_KEYFORM_FLOATS:,}; use fewer keys or fewer such parameters"
        )


def require_layer_parameters(rig: Rig) -> None:
    """Refuse (UserError) a layer moved by more than MAX_LAYER_PARAMETERS parameters
    (counted as ``_motions`` does: tracks of two keys or more that move or fade)."""
    count: dict[str, int] = {}
    for t in rig.tracks:
        if t.keys.size > 1 and (t.opacity is not None or t.draw_order is not None
                                or bool(np.any(t.offsets != 0))):
            count[t.layer] = count.get(t.layer, 0) + 1
    for layer, n in count.items():
        if n > MAX_LAYER_PARAMETERS:
            raise UserError(
                f"layer {layer!r}: moved by {n} parameters, above the exporter's "
                f"{MAX_LAYER_PARAMETERS}"
            )


def plan(rig: Rig, full_grid: bool = False) -> list[LayerPlan]:
    """Plans for every layer, in rig order. Draw orders are shifted so that the smallest
    keyform draw order is 0.5: rig orders that are whole multiples of 1/DRAW_ORDER_SCALE
    then sit half-way between the integers the Core truncates to, out of reach of
    float32 rounding in its interpolation (measured: 48000 interpolated to 47999.99).
    UserError when a layer has too many parameters or the mesh grids too many numbers."""
    require_layer_parameters(rig)
    require_grid_budget(rig)
    _, _, to_cu = cu_scale(rig)
    index = {l.id: i for i, l in enumerate(rig.layers)}
    spread = len(rig.layers) + max(
        [float(np.abs(t.draw_order - index[t.layer]).max()) for t in rig.tracks
         if t.draw_order is not None] or [0.0])
    scale = min(DRAW_ORDER_SCALE, MAX_DRAW_ORDER / (2 * spread + 1))
    plans = [plan_layer(rig, i, to_cu, scale, full_grid) for i in range(len(rig.layers))]
    low = min(float(np.floor(p.mesh.draw_order.min())) for p in plans)
    for p in plans:
        p.mesh.draw_order = p.mesh.draw_order - low + 0.5
    return plans
