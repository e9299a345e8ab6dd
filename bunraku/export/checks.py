"""Checks every exporter makes before it writes anything.

A rig that passes ``bunraku.rig.model.validate`` can still hold what a target format
cannot represent (numbers beyond float32, names a file format cannot encode, canvases
beyond a format's limit). Each check raises :class:`UserError` with one line naming the
object and the limit, so a user's bundle never reaches an exporter's internal
invariants (and library callers that build a Rig in code get the same refusal).
"""

from __future__ import annotations

import numpy as np

from bunraku.errors import UserError
from bunraku.rig.model import Rig

#: The most vertices 16-bit triangle indices can address (moc3 and Inochi2D both use them).
MAX_U16_VERTICES = 65535
#: Largest finite float32: Cubism and Inochi2D runtimes hold parameters in float32.
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: Canvas sides and vertex coordinates (canvas pixels) float32 formats can hold: below
#: 2**24 float32 still resolves whole pixels, beyond it a coordinate is off by pixels.
MAX_FLOAT32_PX = 2**24


def require_layers(rig: Rig) -> None:
    if not rig.layers:
        raise UserError("rig: has no layers; there is nothing to export")


def require_u16_meshes(rig: Rig, limit_name: str) -> None:
    """Every layer mesh must be addressable by 16-bit indices; ``limit_name`` says whose
    limit it is in the message ("the moc3 limit", "Inochi2D's limit")."""
    require_layers(rig)
    for l in rig.layers:
        if l.mesh.vertex_count > MAX_U16_VERTICES:
            raise UserError(
                f"layer {l.id!r}: {l.mesh.vertex_count} vertices exceed {limit_name} of "
                f"{MAX_U16_VERTICES} (16-bit indices)"
            )


def require_textures(rig: Rig, fmt: str) -> None:
    """Every layer texture must hold a pixel: ``fmt`` stores each one as a PNG."""
    for l in rig.layers:
        h, w = l.texture.shape[:2]
        if h < 1 or w < 1:
            raise UserError(f"layer {l.id!r}: texture is {w}x{h} pixels; {fmt} needs at least 1x1")


def _texts(rig: Rig):
    """(what, text) for every string an exporter writes."""
    for l in rig.layers:
        yield f"layer {l.id!r}", "id", l.id
        yield f"layer {l.id!r}", "name", l.name
        yield f"layer {l.id!r}", "part", l.part
    for p in rig.parameters:
        yield f"parameter {p.id!r}", "id", p.id
        yield f"parameter {p.id!r}", "name", p.name


def require_text(rig: Rig) -> None:
    """Every id and name must be Unicode text that UTF-8 can encode: a lone surrogate
    (``\\udc80``, which JSON escapes can smuggle in) fails in every writer."""
    for what, field, text in _texts(rig):
        try:
            text.encode("utf-8")
        except UnicodeEncodeError as e:
            raise UserError(
                f"{what}: {field} holds {text[e.start]!r}, a lone surrogate, not text; "
                "rename it"
            ) from None


def canvas_size(rig: Rig, fmt: str, max_side: int) -> tuple[int, int]:
    """The canvas (width, height) as ints; integral floats (480.0) are accepted, other
    sizes and sides above ``max_side`` (the limit of ``fmt``) refused."""
    out = []
    for name, v in (("width", rig.canvas.width), ("height", rig.canvas.height)):
        # compared before any float() of it: an int of 400 digits has no float
        if v > max_side:
            raise UserError(f"canvas.{name}: {v!r} px is above {fmt}'s limit of {max_side} px")
        if not (v >= 1 and float(v).is_integer()):  # nan fails both
            raise UserError(f"canvas.{name}: {v!r} is not a whole positive number of pixels")
        out.append(int(v))
    return out[0], out[1]


def require_float32_parameters(rig: Rig, fmt: str) -> None:
    """Parameter ranges must survive float32 (how ``fmt``'s runtime holds them): finite,
    within float32, and min < max still after rounding (0..1e-300 is 0..0 there)."""
    for p in rig.parameters:
        lo, de, hi = (float(v) for v in (p.min, p.default, p.max))
        if not all(abs(v) <= FLOAT32_MAX for v in (lo, de, hi)):  # also refuses nan
            raise UserError(
                f"parameter {p.id!r}: range [{lo!r}, {hi!r}] (default {de!r}) is beyond "
                f"float32 (±{FLOAT32_MAX:.4g}), which {fmt} stores parameters in"
            )
        if not np.float32(lo) < np.float32(hi):
            raise UserError(
                f"parameter {p.id!r}: range [{lo!r}, {hi!r}] is empty in float32, which {fmt} "
                "stores parameters in"
            )
        if hi - lo > FLOAT32_MAX:
            raise UserError(
                f"parameter {p.id!r}: range [{lo!r}, {hi!r}] is wider than float32 holds "
                f"(±{FLOAT32_MAX:.4g}), which {fmt} stores parameters in"
            )


def require_opacity_tracks(rig: Rig, fmt: str) -> None:
    """Opacity track values must lie in [0, 1] (``Track``'s contract): the runtime clips
    the interpolated sum, ``fmt`` interpolates values clipped at each key, so a value
    outside would export a different fade."""
    for t in rig.tracks:
        if t.opacity is not None and t.opacity.size and not (
                (t.opacity >= 0).all() and (t.opacity <= 1).all()):
            bad = t.opacity[(t.opacity < 0) | (t.opacity > 1)][0]
            raise UserError(
                f"layer {t.layer!r}, parameter {t.parameter!r}: opacity {float(bad):g} is "
                f"outside [0, 1], which {fmt} cannot reproduce"
            )


def require_reach(rig: Rig, fmt: str, limit_px: float = MAX_FLOAT32_PX) -> None:
    """No vertex may reach beyond ``limit_px`` canvas pixels from the canvas origin in any
    pose. Bound: rest coordinate plus the largest offset of every track of the layer
    (tracks add), computed in float64 so the check itself cannot overflow."""
    scale = float(rig.canvas.scale)
    centre = max(float(rig.canvas.width), float(rig.canvas.height)) / 2.0
    extra: dict[str, np.ndarray] = {}
    for t in rig.tracks:
        if t.offsets.size:
            m = np.abs(t.offsets.astype(np.float64)).max(axis=0)  # (N, 2)
            extra[t.layer] = extra.get(t.layer, 0.0) + m
    for l in rig.layers:
        v = l.mesh.vertices
        if not v.size:
            continue
        reach = np.abs(v.astype(np.float64)) + extra.get(l.id, 0.0)
        px = float(reach.max()) * scale + centre
        if not px <= limit_px:
            raise UserError(
                f"layer {l.id!r}: vertices reach {px:.4g} px from the canvas (mesh plus track "
                f"offsets); {fmt} holds coordinates up to {limit_px:.0f} px"
            )


def require_boxes(rig: Rig, fmt: str, limit_px: int) -> None:
    """Every layer box must lie within ±``limit_px`` canvas pixels (edges included)."""
    for l in rig.layers:
        x, y, w, h = l.box
        if not all(-limit_px <= e <= limit_px for e in (x, y, x + w, y + h)):
            raise UserError(
                f"layer {l.id!r}: box {list(l.box)} reaches beyond ±{limit_px} px, "
                f"{fmt}'s limit"
            )
