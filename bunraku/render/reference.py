"""A NumPy reference rasterizer: the test oracle of the GL renderer.

It models what the GL path does with nothing but arithmetic: pixel-centre sampling of a
2x supersampled grid, barycentric interpolation of UVs, trilinear sampling of the same
premultiplied mip chain (level chosen from the triangle's UV-to-screen derivatives as GL
does), "over" compositing back to front, and the 2x2 box resolve. Slow (seconds), exact
enough to hold the GL renderer to >= 40 dB.
"""

from __future__ import annotations

import numpy as np

from bunraku.render.gl import SUPERSAMPLE, output_size
from bunraku.render.textures import (
    composite,
    composite_background,
    downsample2,
    mip_chain,
    premultiply,
    to_straight_uint8,
)
from bunraku.rig.model import Rig
from bunraku.rig.pose import pose


def _bilinear(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Clamp-to-edge bilinear sample of (h, w, 4) at normalised (u, v), texel centres at (i+0.5)/w."""
    h, w = tex.shape[:2]
    x = u * w - 0.5
    y = v * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    xa, xb = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    ya, yb = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
    top = tex[ya, xa] * (1 - fx) + tex[ya, xb] * fx
    bot = tex[yb, xa] * (1 - fx) + tex[yb, xb] * fx
    return top * (1 - fy) + bot * fy


def _trilinear(levels: list[np.ndarray], u: np.ndarray, v: np.ndarray, lod: float) -> np.ndarray:
    if lod <= 0.0:
        return _bilinear(levels[0], u, v)
    lod = min(lod, len(levels) - 1)
    lo = int(np.floor(lod))
    hi = min(lo + 1, len(levels) - 1)
    f = lod - lo
    a = _bilinear(levels[lo], u, v)
    if f == 0.0 or hi == lo:
        return a
    return a * (1 - f) + _bilinear(levels[hi], u, v) * f


def _raster(layer, px: np.ndarray, fw: int, fh: int) -> np.ndarray:
    """One layer's premultiplied colour (fh, fw, 4) float64 at full opacity, its mesh at
    ``px`` (framebuffer pixels)."""
    m = layer.mesh
    levels = mip_chain(premultiply(layer.texture))
    th, tw = levels[0].shape[:2]
    layer_rgba = np.zeros((fh, fw, 4), np.float64)
    filled = np.zeros((fh, fw), bool)
    for tri in m.triangles:
        P = px[tri]
        UV = m.uvs[tri].astype(np.float64)
        x0, y0 = np.floor(P.min(axis=0)).astype(int)
        x1, y1 = np.ceil(P.max(axis=0)).astype(int)
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, fw), min(y1, fh)
        if x1 <= x0 or y1 <= y0:
            continue
        d = (P[1, 0] - P[0, 0]) * (P[2, 1] - P[0, 1]) - (P[2, 0] - P[0, 0]) * (P[1, 1] - P[0, 1])
        if abs(d) < 1e-12:
            continue
        gx, gy = np.meshgrid(np.arange(x0, x1) + 0.5, np.arange(y0, y1) + 0.5)
        b1 = ((gx - P[0, 0]) * (P[2, 1] - P[0, 1]) - (P[2, 0] - P[0, 0]) * (gy - P[0, 1])) / d
        b2 = ((P[1, 0] - P[0, 0]) * (gy - P[0, 1]) - (gx - P[0, 0]) * (P[1, 1] - P[0, 1])) / d
        b0 = 1.0 - b1 - b2
        inside = (b0 >= 0) & (b1 >= 0) & (b2 >= 0)
        inside &= ~filled[y0:y1, x0:x1]
        if not inside.any():
            continue
        u = b0[inside] * UV[0, 0] + b1[inside] * UV[1, 0] + b2[inside] * UV[2, 0]
        v = b0[inside] * UV[0, 1] + b1[inside] * UV[1, 1] + b2[inside] * UV[2, 1]
        # UV derivatives per framebuffer pixel are constant over an affine triangle
        J = np.linalg.solve(
            np.array([[P[1, 0] - P[0, 0], P[2, 0] - P[0, 0]], [P[1, 1] - P[0, 1], P[2, 1] - P[0, 1]]]).T,
            np.array([UV[1] - UV[0], UV[2] - UV[0]]),
        )  # rows: d(uv)/dx, d(uv)/dy
        rho = max(np.hypot(J[0, 0] * tw, J[0, 1] * th), np.hypot(J[1, 0] * tw, J[1, 1] * th))
        lod = float(np.log2(rho)) if rho > 0 else 0.0
        colour = _trilinear(levels, u, v, lod)
        ys, xs = np.nonzero(inside)
        layer_rgba[ys + y0, xs + x0] = colour
        filled[y0:y1, x0:x1] |= inside
    return layer_rgba


def render_reference_premultiplied(rig: Rig, values: dict[str, float] | None = None, size: int | None = None) -> np.ndarray:
    """(H, W, 4) float64 premultiplied RGBA in [0, 1], same framing as ``gl.Renderer``:
    clipped layers are scaled by the union of their mask layers' alpha (drawn "over" at
    full opacity and stored 8-bit, as the GL mask target is)."""
    W, H = output_size(rig, size)
    fw, fh = W * SUPERSAMPLE, H * SUPERSAMPLE
    p = pose(rig, values)
    out = np.zeros((fh, fw, 4), np.float64)
    # shared frame -> framebuffer pixels
    s = 0.5 * max(rig.canvas.width, rig.canvas.height)
    scale = np.array([fw / rig.canvas.width, fh / rig.canvas.height])
    centre = 0.5 * np.array([rig.canvas.width, rig.canvas.height])
    masks = rig.mask_indices()
    used = {m for ms in masks for m in ms}
    rasters: dict[int, np.ndarray] = {}  # mask layers only: the others are drawn once

    def raster(li: int) -> np.ndarray:
        if li in rasters:
            return rasters[li]
        r = _raster(rig.layers[li], (p.vertices[li] * s + centre) * scale, fw, fh)
        if li in used:
            rasters[li] = r
        return r

    for li in p.order:
        layer = rig.layers[li]
        if layer.mesh.triangle_count == 0 or p.opacity[li] <= 0:
            continue
        layer_rgba = raster(li) * p.opacity[li]
        if masks[li]:
            cover = np.zeros((fh, fw), np.float64)
            for m in masks[li]:
                a = raster(m)[..., 3]
                # each "over" lands in an 8-bit target, as in GL
                cover = np.rint((a + cover * (1.0 - a)) * 255.0) / 255.0
            layer_rgba = layer_rgba * (1.0 - cover if layer.mask_inverted else cover)[..., None]
        composite(out, layer_rgba, layer.blend)
    return downsample2(out)


def render_reference(rig: Rig, values: dict[str, float] | None = None, size: int | None = None,
                     background: tuple[int, int, int] | None = None) -> np.ndarray:
    """(H, W, 4) uint8 straight-alpha RGBA; the oracle twin of ``bunraku.render.render``."""
    img = render_reference_premultiplied(rig, values, size)
    if background is not None:
        img = composite_background(img, background)
    return to_straight_uint8(img)
