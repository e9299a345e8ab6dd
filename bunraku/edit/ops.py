"""Texture operations that keep a layer's rig valid (paper §3.4, "texture editing").

A layer's mesh UVs come from its alpha, so an edit may change RGB only. Every operation
here maps an (h, w, 3) uint8 RGB array to a new one of the same size; :func:`finish`
puts the original alpha (and so the original size) back and, with a protect mask, the
original RGB of the protected pixels. Textures are straight-alpha RGBA, sRGB.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from bunraku.errors import UserError
from bunraku.images import read_rgba
from bunraku.rig import Rig

# Layers whose visible pixels define "skin" for --protect-skin (taxonomy subclasses that
# hold bare skin only; arms/upper_* is left out because it also holds sleeves).
SKIN_CLASSES: tuple[str, ...] = ("face/skin", "torso/neck", "torso/body", "arms/hand_l", "arms/hand_r")
# Share of the skin layers' opaque pixels the default skin radius covers; the rest is
# line art and highlights, which must not widen the protected colour range.
SKIN_COVERAGE = 0.9
# --map-color's default reach in CIELAB Delta E 76 (about 4x the just-noticeable 2.3):
# a flat fill plus its compression and anti-aliasing noise, not its drawn shadows.
DEFAULT_TOLERANCE = 10.0


def _to_float(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb, np.float32) / 255.0


def _to_uint8(rgb01: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(rgb01 * 255.0), 0, 255).astype(np.uint8)


def to_lab(rgb: np.ndarray) -> np.ndarray:
    """sRGB uint8 (..., 3) -> CIELAB float32 (..., 3) (L in [0, 100]), D65."""
    import cv2  # here, not at import: `bunraku --help` stays free of OpenCV

    a = _to_float(rgb).reshape(-1, 1, 3)
    return cv2.cvtColor(a, cv2.COLOR_RGB2Lab).reshape(np.shape(rgb))


def from_lab(lab: np.ndarray) -> np.ndarray:
    """CIELAB float32 (..., 3) -> sRGB uint8 (..., 3), out-of-gamut colours clipped."""
    import cv2  # here, not at import: `bunraku --help` stays free of OpenCV

    a = np.asarray(lab, np.float32).reshape(-1, 1, 3)
    return _to_uint8(cv2.cvtColor(a, cv2.COLOR_Lab2RGB)).reshape(np.shape(lab))


def parse_color(text: str, option: str) -> np.ndarray:
    """``"#RRGGBB"``, ``"RRGGBB"`` or ``"R,G,B"`` (0-255) -> uint8 (3,)."""
    t = text.strip()
    m = re.fullmatch(r"#?([0-9a-fA-F]{6})", t)
    if m:
        return np.frombuffer(bytes.fromhex(m.group(1)), np.uint8).copy()
    parts = t.split(",")
    if len(parts) == 3:
        try:
            vals = [int(p) for p in parts]
        except ValueError:
            vals = []
        if len(vals) == 3 and all(0 <= v <= 255 for v in vals):
            return np.array(vals, np.uint8)
    raise UserError(f"{option} {text!r}: expected a colour as #RRGGBB or R,G,B with 0-255 values")


def check_finite(*options: tuple[str, float | None]) -> None:
    """Raise ``UserError`` naming the first (option, value) whose value is NaN or infinite
    (``None``, an option not given, passes): no edit has a meaning for them."""
    for option, v in options:
        if v is not None and not math.isfinite(v):
            raise UserError(f"{option} {v}: must be a finite number")


def hsv_shift(rgb: np.ndarray, hue: float = 0.0, saturation: float = 1.0, value: float = 1.0) -> np.ndarray:
    """Rotate hue by ``hue`` degrees and scale saturation and value by the given factors
    (1 = unchanged; results clipped to [0, 1]). HSV of sRGB, float precision."""
    import cv2  # here, not at import: `bunraku --help` stays free of OpenCV

    check_finite(("--hue", hue), ("--saturation", saturation), ("--value", value))
    if saturation < 0 or value < 0:
        raise UserError("--saturation/--value: factors must be >= 0 (1 leaves the channel unchanged)")
    hsv = cv2.cvtColor(_to_float(rgb), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = np.mod(hsv[..., 0] + np.float32(hue), 360.0)
    hsv[..., 1] = np.clip(hsv[..., 1] * np.float32(saturation), 0.0, 1.0)
    hsv[..., 2] = np.clip(hsv[..., 2] * np.float32(value), 0.0, 1.0)
    return _to_uint8(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB))


def color_distance(rgb: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """CIE76 colour difference (Delta E, Euclidean in CIELAB) of every pixel to ``ref``."""
    return np.linalg.norm(to_lab(rgb) - to_lab(np.asarray(ref, np.uint8).reshape(1, 3))[0], axis=-1)


def map_color(rgb: np.ndarray, src: np.ndarray, dst: np.ndarray, tolerance: float) -> np.ndarray:
    """Recolour the pixels within ``tolerance`` (Delta E 76) of ``src``: each is moved by
    the CIELAB difference ``dst - src``, so shading inside the matched range is kept."""
    check_finite(("--tolerance", tolerance))
    if tolerance < 0:
        raise UserError("--tolerance: must be >= 0 (a CIELAB Delta E)")
    hit = color_distance(rgb, src) <= tolerance
    out = np.array(rgb, np.uint8, copy=True)
    if hit.any():
        shift = to_lab(np.asarray(dst, np.uint8).reshape(1, 3))[0] - to_lab(np.asarray(src, np.uint8).reshape(1, 3))[0]
        out[hit] = from_lab(to_lab(out[hit]) + shift)
    return out


def load_image_rgb(path: str) -> np.ndarray:
    """An image file's RGB as (h, w, 3) uint8 (any alpha it has is dropped: the layer's
    own alpha is restored after the edit). Read by :func:`bunraku.images.read_rgba`, so
    the tool's one pixel limit holds (checked on the header, before decoding)."""
    if not Path(path).exists():
        raise UserError(f"{path}: no such image")
    return np.ascontiguousarray(read_rgba(path, min_side=1)[..., :3])


def replace_rgb(shape: tuple[int, int], image: np.ndarray, fit: bool, source: str = "--replace") -> np.ndarray:
    """The RGB of ``image`` for a layer of ``shape`` (h, w). A different size is an error
    unless ``fit``, which resizes (Lanczos) to exactly (h, w), aspect not kept."""
    h, w = shape
    ih, iw = image.shape[:2]
    if (ih, iw) == (h, w):
        return np.array(image[..., :3], np.uint8, copy=True)
    if not fit:
        raise UserError(
            f"{source}: image is {iw}x{ih} but the layer is {w}x{h} "
            f"(pass --fit to resize it; the layer's size and alpha are kept either way)"
        )
    return np.asarray(Image.fromarray(np.ascontiguousarray(image[..., :3])).resize((w, h), Image.LANCZOS))


@dataclass(frozen=True)
class SkinModel:
    """Skin colour for --protect-skin: a CIELAB centre and a Delta E radius."""

    lab: np.ndarray
    radius: float


def skin_model(rig: Rig, radius: float | None = None) -> SkinModel:
    """The skin colour of ``rig``, taken from its bare-skin layers (``SKIN_CLASSES``): the
    median CIELAB colour of their opaque pixels and, unless given, the radius that holds
    ``SKIN_COVERAGE`` of them."""
    px = [l.texture[l.texture[..., 3] == 255][:, :3] for l in rig.layers if l.cls in SKIN_CLASSES]
    px = np.concatenate(px) if px else np.zeros((0, 3), np.uint8)
    if len(px) == 0:
        raise UserError(
            f"--protect-skin: the rig has no opaque pixels in a skin layer ({', '.join(SKIN_CLASSES)}) "
            f"to take the skin colour from"
        )
    lab = to_lab(px)
    centre = np.median(lab, axis=0)
    if radius is None:
        radius = float(np.quantile(np.linalg.norm(lab - centre, axis=1), SKIN_COVERAGE))
    return SkinModel(centre.astype(np.float32), float(radius))


def skin_mask(rgb: np.ndarray, skin: SkinModel) -> np.ndarray:
    """(h, w) bool: the pixels whose colour lies within ``skin.radius`` of the skin centre."""
    return np.linalg.norm(to_lab(rgb) - skin.lab, axis=-1) <= skin.radius


def finish(original: np.ndarray, rgb: np.ndarray, protect: np.ndarray | None = None) -> np.ndarray:
    """The edited RGBA texture: ``rgb`` with the original alpha (and size) restored and the
    original RGB kept wherever ``protect`` is True."""
    if rgb.shape != original.shape[:2] + (3,):
        raise ValueError(f"edited RGB is {rgb.shape}, the layer is {original.shape[:2]}")
    out = np.array(original, np.uint8, copy=True)
    keep = np.zeros(original.shape[:2], bool) if protect is None else protect
    out[..., :3] = np.where(keep[..., None], original[..., :3], rgb)
    return out
