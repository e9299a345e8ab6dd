"""The built-in example: a small anime-style character drawn by code (no third-party art).

Every layer is drawn at 4x on the full canvas with Pillow and box-filtered down, which
gives the soft anti-aliased alpha edges real illustrations have; the layer is then
cropped to its alpha box with a 2-px transparent margin. Coordinates in this module are
canvas pixels (x right, y down) on a 480 x 640 canvas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

WIDTH, HEIGHT = 480, 640
SS = 4  # drawing supersampling factor
MARGIN = 2

SKIN = (255, 226, 208)
SKIN_SHADE = (244, 200, 182)
HAIR = (92, 64, 142)
HAIR_DARK = (70, 46, 112)
SHIRT = (74, 120, 200)
SKIRT = (40, 48, 92)
SOCK = (240, 240, 248)
SHOE = (60, 40, 40)
IRIS = (122, 60, 170)
LASH = (48, 30, 52)
RIBBON = (220, 50, 70)


@dataclass
class DrawnLayer:
    """A drawn layer: id, display name, taxonomy subclass, PSD group, motion group, depth
    (parallax factor for head turns), its RGBA on the whole canvas."""

    id: str
    name: str
    cls: str
    group: str
    motion: str
    depth: float
    canvas_rgba: np.ndarray


def _canvas() -> tuple[Image.Image, ImageDraw.ImageDraw]:
    im = Image.new("RGBA", (WIDTH * SS, HEIGHT * SS), (0, 0, 0, 0))
    return im, ImageDraw.Draw(im)


def _s(pts):
    return [(x * SS, y * SS) for x, y in pts]


def _box(cx, cy, rx, ry):
    return [(cx - rx) * SS, (cy - ry) * SS, (cx + rx) * SS, (cy + ry) * SS]


def _finish(im: Image.Image, shade: tuple[int, int, int] | None = None, top: float = 0, bottom: float = HEIGHT) -> np.ndarray:
    """Downsample to canvas size; optionally blend a vertical shading gradient into RGB."""
    small = np.asarray(im.resize((WIDTH, HEIGHT), Image.Resampling.BOX)).astype(np.float32)
    if shade is not None:
        t = np.clip((np.arange(HEIGHT, dtype=np.float32) - top) / max(bottom - top, 1), 0, 1)[:, None, None]
        small[..., :3] = small[..., :3] * (1 - 0.45 * t) + np.array(shade, np.float32) * (0.45 * t)
    return np.clip(np.rint(small), 0, 255).astype(np.uint8)


def _poly(pts, color, shade=None, top=0, bottom=HEIGHT):
    im, d = _canvas()
    d.polygon(_s(pts), fill=color + (255,))
    return _finish(im, shade, top, bottom)


def _ellipse(cx, cy, rx, ry, color, alpha=255, shade=None):
    im, d = _canvas()
    d.ellipse(_box(cx, cy, rx, ry), fill=color + (alpha,))
    return _finish(im, shade, cy - ry, cy + ry)


def _eye_white(cx):
    im, d = _canvas()
    d.ellipse(_box(cx, 218, 25, 19), fill=(255, 255, 255, 255))
    return _finish(im)


def _iris(cx):
    im, d = _canvas()
    d.ellipse(_box(cx, 220, 14, 17), fill=IRIS + (255,))
    d.ellipse(_box(cx, 223, 7, 9), fill=(50, 20, 80, 255))
    d.ellipse(_box(cx - 5, 213, 4, 4), fill=(255, 255, 255, 255))
    return _finish(im, (200, 150, 230), 203, 237)


def _lash(cx, outer):
    im, d = _canvas()
    # an upper-lid arc, thicker at the outer corner
    d.chord(_box(cx, 220, 28, 22), 190, 350, fill=LASH + (255,))
    d.ellipse(_box(cx, 224, 27, 19), fill=(0, 0, 0, 0))
    d.polygon(_s([(cx + 24 * outer, 208), (cx + 33 * outer, 203), (cx + 27 * outer, 214)]), fill=LASH + (255,))
    return _finish(im)


def _brow(cx):
    im, d = _canvas()
    d.arc(_box(cx, 192, 24, 12), 200, 340, fill=HAIR_DARK + (255,), width=4 * SS)
    return _finish(im)


def _mouth():
    im, d = _canvas()
    d.ellipse(_box(240, 270, 13, 4), fill=(170, 60, 70, 255))
    d.ellipse(_box(240, 271.5, 8, 2), fill=(230, 120, 130, 255))
    return _finish(im)


def _front_hair():
    pts = [(138, 215), (146, 150), (176, 108), (240, 88), (304, 108), (334, 150), (342, 215),
           (322, 178), (312, 196), (296, 160), (280, 190), (262, 150), (248, 186), (232, 148),
           (214, 188), (196, 156), (180, 196), (164, 172), (154, 206)]
    return _poly(pts, HAIR, HAIR_DARK, 90, 210)


def _side_hair(sign):
    x0 = 240 + sign * 100
    pts = [(x0 - 8 * sign, 160), (x0 + 14 * sign, 170), (x0 + 22 * sign, 260), (x0 + 16 * sign, 340),
           (x0 + 4 * sign, 372), (x0 - 4 * sign, 330), (x0 - 10 * sign, 250)]
    return _poly(pts, HAIR, HAIR_DARK, 170, 380)


def _back_hair():
    im, d = _canvas()
    d.ellipse(_box(240, 195, 124, 128), fill=HAIR_DARK + (255,))
    d.polygon(_s([(118, 200), (362, 200), (356, 420), (320, 440), (240, 426), (160, 440), (124, 420)]),
              fill=HAIR_DARK + (255,))
    return _finish(im, (40, 26, 70), 80, 440)


def _ribbon():
    im, d = _canvas()
    d.polygon(_s([(320, 100), (292, 80), (296, 124)]), fill=RIBBON + (255,))
    d.polygon(_s([(320, 100), (350, 78), (346, 122)]), fill=RIBBON + (255,))
    d.ellipse(_box(320, 100, 8, 8), fill=(190, 30, 50, 255))
    return _finish(im)


def _arm(sign):
    x = 240 + sign * 78
    pts = [(x - 6 * sign, 336), (x + 22 * sign, 346), (x + 44 * sign, 470), (x + 20 * sign, 476)]
    return _poly(pts, SHIRT, (50, 84, 160), 336, 476)


def _leg(sign):
    im, d = _canvas()
    x = 240 + sign * 34
    d.rectangle([(x - 16) * SS, 548 * SS, (x + 16) * SS, 612 * SS], fill=SOCK + (255,))
    d.rounded_rectangle([(x - 19) * SS, 604 * SS, (x + 21) * SS, 628 * SS], radius=8 * SS, fill=SHOE + (255,))
    return _finish(im)


def _torso():
    im, d = _canvas()
    d.polygon(_s([(168, 334), (312, 334), (330, 470), (150, 470)]), fill=SHIRT + (255,))
    d.polygon(_s([(212, 334), (268, 334), (240, 372)]), fill=(245, 245, 250, 255))
    d.polygon(_s([(232, 350), (248, 350), (252, 392), (240, 404), (228, 392)]), fill=RIBBON + (255,))
    return _finish(im, (40, 80, 160), 334, 470)


def draw_layers() -> list[DrawnLayer]:
    """All layers, back to front, on the full canvas."""
    L = DrawnLayer
    return [
        L("hair_back", "Back hair", "hair/back", "Head", "head", -0.6, _back_hair()),
        L("leg_r", "Leg R", "lower_body/leg_r", "Body", "legs", 0.0, _leg(-1)),
        L("leg_l", "Leg L", "lower_body/leg_l", "Body", "legs", 0.0, _leg(+1)),
        L("neck", "Neck", "torso/neck", "Body", "neck", 0.0,
          _poly([(216, 280), (264, 280), (266, 346), (214, 346)], SKIN, SKIN_SHADE, 280, 346)),
        L("skirt", "Skirt", "lower_body/skirt", "Body", "skirt", 0.0,
          _poly([(152, 458), (328, 458), (368, 560), (112, 560)], SKIRT, (20, 24, 60), 458, 560)),
        L("torso", "Shirt", "torso/garment", "Body", "body", 0.0, _torso()),
        L("arm_r", "Arm R", "arms/upper_r", "Body", "body", 0.0, _arm(-1)),
        L("arm_l", "Arm L", "arms/upper_l", "Body", "body", 0.0, _arm(+1)),
        L("hand_r", "Hand R", "arms/hand_r", "Body", "body", 0.0, _ellipse(240 - 110, 484, 15, 15, SKIN)),
        L("hand_l", "Hand L", "arms/hand_l", "Body", "body", 0.0, _ellipse(240 + 110, 484, 15, 15, SKIN)),
        L("face", "Face", "face/skin", "Head", "head", 0.2, _face()),
        L("cheek", "Blush", "face/cheek", "Head", "head", 0.45,
          _merge(_ellipse(190, 250, 17, 8, (255, 130, 150), 110), _ellipse(290, 250, 17, 8, (255, 130, 150), 110))),
        L("eye_white_r", "Eye white R", "eyes/white_r", "Head/Eye R", "eye_r", 0.5, _eye_white(200)),
        L("iris_r", "Iris R", "eyes/iris_r", "Head/Eye R", "eye_r", 0.55, _iris(200)),
        L("lash_r", "Lash R", "eyes/lash_r", "Head/Eye R", "lash_r", 0.55, _lash(200, -1)),
        L("eye_white_l", "Eye white L", "eyes/white_l", "Head/Eye L", "eye_l", 0.5, _eye_white(280)),
        L("iris_l", "Iris L", "eyes/iris_l", "Head/Eye L", "eye_l", 0.55, _iris(280)),
        L("lash_l", "Lash L", "eyes/lash_l", "Head/Eye L", "lash_l", 0.55, _lash(280, +1)),
        L("brow_r", "Brow R", "eyes/brow_r", "Head", "head", 0.6, _brow(200)),
        L("brow_l", "Brow L", "eyes/brow_l", "Head", "head", 0.6, _brow(280)),
        L("mouth", "Mouth", "mouth/lips", "Head", "mouth", 0.5, _mouth()),
        L("hair_side_r", "Side hair R", "hair/side_r", "Head", "head", 0.3, _side_hair(-1)),
        L("hair_side_l", "Side hair L", "hair/side_l", "Head", "head", 0.3, _side_hair(+1)),
        L("hair_front", "Bangs", "hair/front", "Head", "head", 0.8, _front_hair()),
        L("ribbon", "Ribbon", "head_accessory/ornament", "Head", "head", 0.7, _ribbon()),
    ]


def _face() -> np.ndarray:
    im, d = _canvas()
    d.ellipse(_box(240, 196, 94, 96), fill=SKIN + (255,))
    d.polygon(_s([(150, 220), (330, 220), (290, 286), (240, 300), (190, 286)]), fill=SKIN + (255,))
    return _finish(im, SKIN_SHADE, 150, 300)


def _merge(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Straight-alpha 'over' of b onto a (both canvas-sized uint8 RGBA)."""
    fa, fb = a.astype(np.float32) / 255, b.astype(np.float32) / 255
    al = fb[..., 3:4] + fa[..., 3:4] * (1 - fb[..., 3:4])
    rgb = (fb[..., :3] * fb[..., 3:4] + fa[..., :3] * fa[..., 3:4] * (1 - fb[..., 3:4])) / np.maximum(al, 1e-6)
    return np.clip(np.rint(np.concatenate([rgb, al], -1) * 255), 0, 255).astype(np.uint8)


def crop_box(canvas_rgba: np.ndarray, margin: int = MARGIN) -> tuple[int, int, int, int]:
    """(x, y, w, h) canvas-pixel box of the alpha > 0 region plus ``margin`` (clipped)."""
    ys, xs = np.nonzero(canvas_rgba[..., 3])
    x0, y0 = max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0)
    x1, y1 = min(int(xs.max()) + 1 + margin, canvas_rgba.shape[1]), min(int(ys.max()) + 1 + margin, canvas_rgba.shape[0])
    return x0, y0, x1 - x0, y1 - y0
