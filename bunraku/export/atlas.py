"""Pack layer textures into power-of-two texture atlases for Cubism.

Each layer texture is copied 1:1 (no resampling) into a shelf of a square power-of-two
atlas with a transparent margin around it; a texture larger than a page (with its
margin) is first scaled down to fit, by area averaging of premultiplied colour, and
named in ``Atlas.notes`` (its mesh's UVs are relative, so they need no change). The colour of every fully transparent texel
(inside a layer and in its margin) is set to the nearest opaque texel's colour: the
official renderer filters straight-alpha texels and multiplies by alpha afterwards, so
black transparent texels would darken edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from bunraku.errors import UserError
from bunraku.export.checks import require_layers
from bunraku.render.textures import premultiply, to_straight_uint8
from bunraku.rig.model import Rig

#: Default atlas side: what every Cubism runtime accepts.
MAX_ATLAS = 4096
#: The page sizes offered (``--atlas``): VTube Studio takes up to 8192.
ATLAS_SIZES = (2048, 4096, 8192)
#: Smallest atlas side worth making.
MIN_ATLAS = 256
#: Transparent texels kept around every layer so mipmaps and bilinear filtering of one
#: layer never reach its neighbour (mip level 3 still has one texel of margin).
MARGIN = 8
#: Default budget: Cubism models usually carry one to four textures.
MAX_ATLASES = 8


@dataclass
class Atlas:
    """images: (S, S, 4) uint8 straight-alpha RGBA per atlas.
    placement: per layer (atlas index, x, y) of its texture's top-left texel, atlas px.
    sizes: per layer (w, h) of its texture in the atlas (smaller than the layer's own
    where it was scaled down to fit). notes: one line per scaled-down layer."""

    images: list[np.ndarray]
    placement: list[tuple[int, int, int]]
    sizes: list[tuple[int, int]]
    notes: list[str]

    def uvs(self, rig: Rig) -> list[np.ndarray]:
        """Per layer (N, 2) float64 UVs into its atlas, image space (v down)."""
        out = []
        for l, (a, x, y), (w, h) in zip(rig.layers, self.placement, self.sizes):
            s = float(self.images[a].shape[0])
            uv = l.mesh.uvs.astype(np.float64)
            out.append(np.stack([(x + uv[:, 0] * w) / s, (y + uv[:, 1] * h) / s], axis=1))
        return out


def _shelf(sizes: list[tuple[int, int]], order: list[int], side: int) -> tuple[dict, list[int]]:
    """Shelf-pack ``order`` (tallest first) into one side x side atlas; returns the
    {layer: (x, y)} that fit and the layers left over."""
    placed: dict[int, tuple[int, int]] = {}
    left: list[int] = []
    x = y = shelf_h = 0
    for i in order:
        w, h = sizes[i][0] + 2 * MARGIN, sizes[i][1] + 2 * MARGIN
        if w > side or h > side:
            left.append(i)
            continue
        if x + w > side:
            x, y, shelf_h = 0, y + shelf_h, 0
        if y + h > side:
            left.append(i)
            continue
        placed[i] = (x + MARGIN, y + MARGIN)
        x += w
        shelf_h = max(shelf_h, h)
    return placed, left


def _bleed(img: np.ndarray) -> np.ndarray:
    """Copy the nearest opaque colour into every texel with alpha 0 (alpha untouched)."""
    alpha = img[..., 3]
    if not (alpha > 0).any() or (alpha > 0).all():
        return img
    # distanceTransform labels each pixel with its nearest zero pixel: make opaque zero.
    src = np.where(alpha > 0, 0, 255).astype(np.uint8)
    _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(alpha > 0)
    # Labels of zero pixels are numbered 1.. in row-major scan order.
    lut_y = np.zeros(ys.size + 1, np.int64)
    lut_x = np.zeros(xs.size + 1, np.int64)
    lut_y[1:], lut_x[1:] = ys, xs
    out = img.copy()
    ny, nx = lut_y[labels], lut_x[labels]
    out[..., :3] = img[ny, nx, :3]
    out[..., 3] = alpha
    return out


def require_uvs(rig: Rig) -> None:
    """Every UV must land in its layer's texture or the transparent margin around it:
    further out it would sample a neighbouring layer of the atlas."""
    for l in rig.layers:
        h, w = l.texture.shape[:2]
        uv = l.mesh.uvs.astype(np.float64)
        if not uv.size:
            continue
        px = uv * np.array([w, h])
        if px.min() < -MARGIN or (px - np.array([w, h])).max() > MARGIN:
            worst = uv[np.argmax(np.maximum(-px, px - np.array([w, h])).max(axis=1))]
            raise UserError(
                f"layer {l.id!r}: mesh UV ({worst[0]:.4g}, {worst[1]:.4g}) lies outside its "
                f"{w}x{h} texture (UVs are 0..1, plus {MARGIN} px of margin)"
            )


def fit_texture(texture: np.ndarray, max_side: int) -> np.ndarray:
    """``texture`` (h, w, 4) uint8 straight alpha, scaled down (aspect kept) so that its
    longer side is at most ``max_side`` px: area averaging of premultiplied colour, so
    no dark fringe appears where opaque and transparent texels meet. Unchanged if it fits."""
    h, w = texture.shape[:2]
    if max(w, h) <= max_side:
        return texture
    k = max_side / max(w, h)
    size = (max(1, min(max_side, round(w * k))), max(1, min(max_side, round(h * k))))
    return to_straight_uint8(cv2.resize(premultiply(texture), size, interpolation=cv2.INTER_AREA))


def pack(rig: Rig, max_size: int = MAX_ATLAS, max_atlases: int = MAX_ATLASES) -> Atlas:
    """Pack every layer's texture into ``max_size`` px pages, scaling down those larger
    than a page; raise UserError when they do not fit ``max_atlases`` pages or a UV
    leaves its texture."""
    require_layers(rig)
    require_uvs(rig)
    textures, notes = [], []
    for l in rig.layers:
        tex = fit_texture(l.texture, max_size - 2 * MARGIN)
        if tex is not l.texture:
            notes.append(f"layer {l.id!r}: texture {l.texture.shape[1]}x{l.texture.shape[0]} scaled down to "
                         f"{tex.shape[1]}x{tex.shape[0]} to fit a {max_size}x{max_size} atlas page")
        textures.append(tex)
    sizes = [(t.shape[1], t.shape[0]) for t in textures]
    order = sorted(range(len(sizes)), key=lambda i: (-sizes[i][1], -sizes[i][0], i))
    atlases: list[tuple[int, dict]] = []
    left = order
    while left:
        if len(atlases) == max_atlases:
            raise UserError(
                f"rig: its {len(sizes)} layer textures need more than {max_atlases} atlases of "
                f"{max_size}x{max_size}"
            )
        side = MIN_ATLAS
        while True:
            placed, rest = _shelf(sizes, left, side)
            if not rest or side >= max_size:
                break
            side *= 2
        if not placed:
            raise UserError(f"rig: layer textures cannot be packed into {max_size}px atlases")
        atlases.append((side, placed))
        left = rest
    images, placement = [], [None] * len(sizes)
    for a, (side, placed) in enumerate(atlases):
        img = np.zeros((side, side, 4), np.uint8)
        for i, (x, y) in placed.items():
            w, h = sizes[i]
            tex = textures[i]
            x0, y0 = x - MARGIN, y - MARGIN
            region = np.zeros((h + 2 * MARGIN, w + 2 * MARGIN, 4), np.uint8)
            region[MARGIN : MARGIN + h, MARGIN : MARGIN + w] = tex
            img[y0 : y0 + region.shape[0], x0 : x0 + region.shape[1]] = _bleed(region)
            placement[i] = (a, x, y)
        images.append(img)
    return Atlas(images, placement, sizes, notes)  # type: ignore[arg-type]
