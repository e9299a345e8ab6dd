"""The Rig: the one asset every stage of Bunraku reads or writes (paper Eq. 1).

Frames
------
*Canvas pixels*: x right, y down, origin at the top-left corner of the canvas.
*Shared frame* (a.k.a. frame units): ``v = (p - centre) / (max(W, H) / 2)`` with the
canvas centre ``((W) / 2, (H) / 2)``; x right, y down, aspect kept, so the longer canvas
side spans [-1, 1]. All mesh vertices and all offsets are stored in the shared frame.
*UVs*: into the layer's own texture, u right and v down, (0, 0) the top-left corner of
the texture's first texel, (1, 1) the bottom-right corner of its last.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from numbers import Integral

import numpy as np

from bunraku.geometry import starts
from bunraku.images import MAX_PIXELS
from bunraku.rig.taxonomy import SUBCLASSES

#: Largest canvas side and area. Real Cubism canvases reach about 8000 px a side; the
#: canvas is only a coordinate frame here, but exporters and renderers size buffers from it.
MAX_CANVAS_SIDE = 32768
MAX_CANVAS_PIXELS = 16384 * 16384
#: All layer textures together (RGBA, 4 bytes a pixel: 512 MiB); one texture is at most
#: ``MAX_PIXELS``, the tool's one image limit.
MAX_TEXTURE_PIXELS_TOTAL = 8 * MAX_PIXELS
#: Vertices and triangles of all layers together (real rigs hold about 10,000 vertices;
#: ``pose`` prints every vertex, and the runtime holds several float64 copies of them).
MAX_VERTICES = 1 << 21
MAX_TRIANGLES = 1 << 22
#: A layer box's corner lies within this many pixels of the canvas origin (int32-safe
#: for every exporter, far beyond any real layer).
MAX_BOX_COORD = 1 << 24
#: Vertices, UVs and offsets in shared-frame units: 100,000 canvas half-widths is far
#: beyond any real layer, and keeps sums of thousands of offsets finite in float32.
MAX_COORD = 1e5
F32_MAX = float(np.finfo(np.float32).max)


@dataclass
class Canvas:
    width: int
    height: int

    @property
    def scale(self) -> float:
        """Canvas pixels per shared-frame unit."""
        return max(self.width, self.height) / 2.0

    def to_frame(self, px: np.ndarray) -> np.ndarray:
        """Canvas pixels (..., 2) -> shared frame units (..., 2), float64."""
        c = np.array([self.width / 2.0, self.height / 2.0])
        return (np.asarray(px, np.float64) - c) / self.scale

    def to_pixels(self, v: np.ndarray) -> np.ndarray:
        """Shared frame units (..., 2) -> canvas pixels (..., 2), float64."""
        c = np.array([self.width / 2.0, self.height / 2.0])
        return np.asarray(v, np.float64) * self.scale + c


#: Layer blend modes (``Layer.blend``), in the order of the moc3 flag values 0, 1, 2.
BLEND_MODES = ("normal", "additive", "multiply")


@dataclass
class Mesh:
    """A layer's triangle mesh.

    vertices: (N, 2) float32, shared frame units.
    triangles: (M, 3) int32 indices into vertices.
    uvs: (N, 2) float32 texture coordinates of each vertex (see module docstring).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    uvs: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, np.float32).reshape(-1, 2)
        self.triangles = np.ascontiguousarray(self.triangles, np.int32).reshape(-1, 3)
        self.uvs = np.ascontiguousarray(self.uvs, np.float32).reshape(-1, 2)

    @property
    def vertex_count(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def triangle_count(self) -> int:
        return int(self.triangles.shape[0])


@dataclass
class Layer:
    """One drawable layer.

    texture: (h, w, 4) uint8 RGBA with straight (not premultiplied) alpha.
    box: (x, y, w, h) integer canvas pixels where the texture sits; w, h match the texture.
    cls: a taxonomy subclass id such as ``"eyes/iris_l"`` (see ``bunraku.rig.taxonomy``).
    opacity: rest opacity in [0, 1].
    part: the source rig's part / group name, if any (kept for merging and display).
    blend: how the layer composites onto what is below it (``BLEND_MODES``, the Cubism
        equations on premultiplied colour): ``normal`` (over), ``additive`` (rgb += src,
        alpha kept), ``multiply`` (rgb = src·dst + dst·(1 - src alpha), alpha kept).
    masks: ids of the layers that clip this one (Cubism drawable masks, PSD clipping): the
        layer is drawn only inside the union of their posed coverage, 1 - Π(1 - αᵢ) with
        αᵢ each mask layer's texture alpha at its posed mesh (its opacity and visibility
        do not count, as in Cubism); empty: unclipped.
    mask_inverted: draw only *outside* that union instead (Cubism's inverted mask).
    """

    id: str
    name: str
    cls: str
    texture: np.ndarray
    box: tuple[int, int, int, int]
    mesh: Mesh
    opacity: float = 1.0
    part: str = ""
    blend: str = "normal"
    masks: tuple[str, ...] = ()
    mask_inverted: bool = False

    def __post_init__(self) -> None:
        self.texture = np.ascontiguousarray(self.texture, np.uint8)
        self.box = tuple(int(b) for b in self.box)  # type: ignore[assignment]
        self.masks = tuple(str(m) for m in self.masks)
        self.mask_inverted = bool(self.mask_inverted)


@dataclass
class Parameter:
    id: str
    min: float
    default: float
    max: float
    name: str = ""

    def clamp(self, value: float) -> float:
        return float(min(max(value, self.min), self.max))

    def unit(self, value: float) -> float:
        """``value`` (the parameter's own units) mapped linearly to [-1, 1] over
        [min, max] (the paper's q̄). Needs ``max > min``."""
        return 2.0 * (value - self.min) / (self.max - self.min) - 1.0

    def towards(self, a: float) -> float:
        """The value a fraction ``a`` in [-1, 1] of the way from the default to the
        maximum (``a > 0``) or to the minimum (``a < 0``): each side scaled on its own, so
        an asymmetric range reaches both ends."""
        return self.default + a * ((self.max - self.default) if a >= 0 else (self.default - self.min))


@dataclass
class Track:
    """Keyposes of one parameter for one layer.

    keys: (K,) float32 parameter values, strictly increasing.
    offsets: (K, N, 2) float32 vertex offsets from the rest mesh at each key, frame units.
    opacity: optional (K,) float32 layer opacity at each key (absolute, in [0, 1]).
    draw_order: optional (K,) float32 draw-order value at each key (absolute; the rest
        draw order of layer i is i).
    """

    layer: str
    parameter: str
    keys: np.ndarray
    offsets: np.ndarray
    opacity: np.ndarray | None = None
    draw_order: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.keys = np.ascontiguousarray(self.keys, np.float32).reshape(-1)
        k = self.keys.shape[0]
        self.offsets = np.ascontiguousarray(self.offsets, np.float32).reshape(k, -1, 2)
        if self.opacity is not None:
            self.opacity = np.ascontiguousarray(self.opacity, np.float32).reshape(k)
        if self.draw_order is not None:
            self.draw_order = np.ascontiguousarray(self.draw_order, np.float32).reshape(k)


@dataclass(eq=False)
class Rig:
    """A drivable character: layers back to front, parameters, and per-(layer, parameter)
    keypose tracks. ``meta`` is free-form JSON-serialisable provenance (source, tool)."""

    canvas: Canvas
    layers: list[Layer]
    parameters: list[Parameter]
    tracks: list[Track] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def layer(self, layer_id: str) -> Layer:
        for l in self.layers:
            if l.id == layer_id:
                return l
        raise KeyError(layer_id)

    def parameter(self, param_id: str) -> Parameter:
        for p in self.parameters:
            if p.id == param_id:
                return p
        raise KeyError(param_id)

    def tracks_of(self, param_id: str) -> list[Track]:
        return [t for t in self.tracks if t.parameter == param_id]

    def rest_values(self) -> dict[str, float]:
        return {p.id: float(p.default) for p in self.parameters}

    def mask_indices(self) -> list[tuple[int, ...]]:
        """Per layer, the indices (into ``layers``) of its mask layers (``Layer.masks``)."""
        index = {l.id: i for i, l in enumerate(self.layers)}
        return [tuple(index[m] for m in l.masks) for l in self.layers]

    def vertex_starts(self) -> np.ndarray:
        """(L+1,) int64: layer i's vertices are ``[starts[i], starts[i+1])`` of all
        layers' vertices concatenated back to front."""
        return starts([l.mesh.vertex_count for l in self.layers])


class RigError(ValueError):
    """A Rig that breaks an invariant; the message names the field."""


def rest_uncovered(layers: list[Layer], box: tuple[int, int, int, int]) -> np.ndarray:
    """(h, w) float64 over the canvas-pixel rectangle ``box`` = (x, y, w, h): the part of
    each pixel that ``layers`` leave uncovered at rest, Π(1 - αᵢ), each αᵢ a layer's
    texture alpha in [0, 1] where it lies at rest (its texture at its own ``box``, 0
    outside it). ``1 -`` it is their union, what they clip to (``Layer.masks``)."""
    x, y, w, h = box
    out = np.ones((h, w), np.float64)
    for layer in layers:
        lx, ly, lw, lh = layer.box
        x0, y0, x1, y1 = max(x, lx), max(y, ly), min(x + w, lx + lw), min(y + h, ly + lh)
        if x1 > x0 and y1 > y0:
            out[y0 - y:y1 - y, x0 - x:x1 - x] *= 1.0 - layer.texture[y0 - ly:y1 - ly, x0 - lx:x1 - lx, 3] / 255.0
    return out


def prune_masks(layers: list[Layer]) -> list[Layer]:
    """``layers`` with every mask id that names none of them removed (and the inverted
    flag of a layer left with no mask): what keeps a subset of a rig's layers valid."""
    ids = {l.id for l in layers}
    out = []
    for l in layers:
        kept = tuple(m for m in l.masks if m in ids)
        if kept != l.masks:
            l = replace(l, masks=kept, mask_inverted=l.mask_inverted and bool(kept))
        out.append(l)
    return out


def _quote(value: object) -> str:
    """``repr(value)``, shortened: error messages stay one short line for ids of any length."""
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


def _is_int(v) -> bool:
    return isinstance(v, Integral) and not isinstance(v, bool)


def check_canvas(width, height) -> None:
    """Raise RigError unless the canvas is integer-sized, positive and within the limits."""
    if not (_is_int(width) and _is_int(height)):
        raise RigError(f"canvas: size {_quote(width)}x{_quote(height)} is not a pair of integers")
    if width < 1 or height < 1:
        raise RigError(f"canvas: size {width}x{height} is not positive")
    if max(width, height) > MAX_CANVAS_SIDE or width * height > MAX_CANVAS_PIXELS:
        raise RigError(
            f"canvas: size {width}x{height} is above the limit of {MAX_CANVAS_SIDE} px a side "
            f"and {MAX_CANVAS_PIXELS:,} pixels"
        )


def check_box(box, what: str) -> None:
    """Raise RigError for a layer box whose size or position is out of bounds. The size
    limit is the texture's (one texture at most ``MAX_PIXELS``)."""
    x, y, w, h = box
    if w < 1 or h < 1:
        raise RigError(f"{what}.box: size {w}x{h} is not positive")
    if w * h > MAX_PIXELS:
        raise RigError(f"{what}.box: {w}x{h} = {w * h:,} pixels, above the limit of {MAX_PIXELS:,} for one texture")
    if max(abs(x), abs(y)) > MAX_BOX_COORD:
        raise RigError(f"{what}.box: position ({x}, {y}) is more than {MAX_BOX_COORD:,} px from the canvas")


def check_totals(vertices: int, triangles: int) -> None:
    """Raise RigError when a rig's vertex or triangle total is above the limit."""
    if vertices > MAX_VERTICES or triangles > MAX_TRIANGLES:
        raise RigError(
            f"layers: {vertices:,} vertices and {triangles:,} triangles in all, above the limit of "
            f"{MAX_VERTICES:,} and {MAX_TRIANGLES:,}"
        )


def _check_coords(arr: np.ndarray, what: str) -> None:
    if not np.isfinite(arr).all():
        raise RigError(f"{what}: non-finite number")
    if arr.size and float(np.abs(arr).max()) > MAX_COORD:
        raise RigError(f"{what}: coordinate {float(np.abs(arr).max()):g} is beyond +-{MAX_COORD:g} frame units")


def validate(rig: Rig) -> None:
    """Check every structural invariant of a Rig; raise RigError naming the first broken one."""
    check_canvas(rig.canvas.width, rig.canvas.height)
    ids = set()
    total = 0
    for i, l in enumerate(rig.layers):
        where = f"layers[{i}] ({_quote(l.id)})"
        if l.id in ids:
            raise RigError(f"{where}.id: duplicate layer id")
        ids.add(l.id)
        if l.cls not in SUBCLASSES:
            raise RigError(f"{where}.class: {_quote(l.cls)} is not a taxonomy subclass")
        if l.texture.ndim != 3 or l.texture.shape[2] != 4:
            raise RigError(f"{where}.texture: expected an RGBA image, got shape {l.texture.shape}")
        check_box(l.box, where)
        x, y, w, h = l.box
        total += w * h
        if total > MAX_TEXTURE_PIXELS_TOTAL:
            raise RigError(f"{where}.texture: the layer textures add up to more than {MAX_TEXTURE_PIXELS_TOTAL:,} pixels")
        if (h, w) != l.texture.shape[:2]:
            raise RigError(
                f"{where}.box: size {w}x{h} disagrees with the texture's "
                f"{l.texture.shape[1]}x{l.texture.shape[0]}"
            )
        m = l.mesh
        if m.uvs.shape != m.vertices.shape:
            raise RigError(f"{where}.mesh.uvs: {m.uvs.shape[0]} uvs for {m.vertex_count} vertices")
        if m.triangles.size and (m.triangles.min() < 0 or m.triangles.max() >= m.vertex_count):
            raise RigError(f"{where}.mesh.triangles: index out of range 0..{m.vertex_count - 1}")
        for name, arr in (("vertices", m.vertices), ("uvs", m.uvs)):
            _check_coords(arr, f"{where}.mesh.{name}")
        if not (0.0 <= l.opacity <= 1.0):
            raise RigError(f"{where}.opacity: {l.opacity} is outside [0, 1]")
        if l.blend not in BLEND_MODES:
            raise RigError(f"{where}.blend: {l.blend!r} is not one of {', '.join(BLEND_MODES)}")
    ids = {l.id for l in rig.layers}
    for i, l in enumerate(rig.layers):
        where = f"layers[{i}] ({_quote(l.id)})"
        for m in l.masks:
            if m not in ids:
                raise RigError(f"{where}.masks: no layer {_quote(m)}")
            if m == l.id:
                raise RigError(f"{where}.masks: a layer cannot clip itself")
        if len(set(l.masks)) != len(l.masks):
            raise RigError(f"{where}.masks: a mask layer is listed twice")
        if l.mask_inverted and not l.masks:
            raise RigError(f"{where}.mask_inverted: set without masks")
    check_totals(sum(l.mesh.vertex_count for l in rig.layers), sum(l.mesh.triangle_count for l in rig.layers))
    pids = set()
    for i, p in enumerate(rig.parameters):
        if p.id in pids:
            raise RigError(f"parameters[{i}].id: duplicate parameter id {_quote(p.id)}")
        pids.add(p.id)
        # keys are float32, so a range beyond float32 could never be keyed
        bounds = np.array([p.min, p.default, p.max], np.float64)
        if not (np.isfinite(bounds).all() and np.abs(bounds).max() <= F32_MAX and p.min <= p.default <= p.max):
            raise RigError(f"parameters[{i}] ({_quote(p.id)}): need min <= default <= max, finite float32 numbers")
        if p.min == p.max:
            raise RigError(f"parameters[{i}] ({_quote(p.id)}): min equals max")
    seen = set()
    counts = {l.id: l.mesh.vertex_count for l in rig.layers}
    for i, t in enumerate(rig.tracks):
        where = f"tracks[{i}] ({_quote(t.layer)}, {_quote(t.parameter)})"
        if t.layer not in counts:
            raise RigError(f"{where}.layer: no such layer")
        if t.parameter not in pids:
            raise RigError(f"{where}.parameter: no such parameter")
        if (t.layer, t.parameter) in seen:
            raise RigError(f"{where}: duplicate track")
        seen.add((t.layer, t.parameter))
        if t.keys.size < 1:
            raise RigError(f"{where}.keys: empty")
        if not np.isfinite(t.keys).all() or np.any(np.diff(t.keys) <= 0):
            raise RigError(f"{where}.keys: must be finite and strictly increasing")
        if t.offsets.shape != (t.keys.size, counts[t.layer], 2):
            raise RigError(
                f"{where}.offsets: shape {t.offsets.shape} disagrees with "
                f"{t.keys.size} keys x {counts[t.layer]} vertices"
            )
        _check_coords(t.offsets, f"{where}.offsets")
        for name in ("opacity", "draw_order"):
            arr = getattr(t, name)
            if arr is not None and not np.isfinite(arr).all():
                raise RigError(f"{where}.{name}: non-finite number")
