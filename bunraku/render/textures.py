"""Layer textures for drawing: premultiplied alpha and the mip chain both renderers use."""

from __future__ import annotations

import cv2
import numpy as np


def premultiply(rgba: np.ndarray) -> np.ndarray:
    """(h, w, 4) uint8 straight alpha -> (h, w, 4) float32 premultiplied, in [0, 1]."""
    f = rgba.astype(np.float32) / 255.0
    f[..., :3] *= f[..., 3:4]
    return f


def mip_chain(premultiplied: np.ndarray) -> list[np.ndarray]:
    """Mip levels of a premultiplied float32 texture, level 0 first, down to 1x1, each
    rounded to the 8-bit grid the GPU stores.

    Each level halves each side (floor, at least 1, as GL sizes them) by area averaging
    the previous level; averaging premultiplied values is what keeps silhouettes free of
    dark or bright halos."""
    levels = [np.ascontiguousarray(premultiplied, np.float32)]
    h, w = premultiplied.shape[:2]
    while h > 1 or w > 1:
        h, w = max(1, h // 2), max(1, w // 2)
        levels.append(cv2.resize(levels[-1], (w, h), interpolation=cv2.INTER_AREA))
    # both renderers sample what the GPU stores: 8-bit texels
    return [quantize8(lv).astype(np.float32) / 255.0 for lv in levels]


def quantize8(levels_or_level: np.ndarray) -> np.ndarray:
    """A float [0, 1] texture level as the uint8 texels the GPU stores."""
    return np.clip(np.rint(levels_or_level * 255.0), 0, 255).astype(np.uint8)


def to_straight_uint8(premultiplied: np.ndarray) -> np.ndarray:
    """(H, W, 4) float premultiplied in [0, 1] -> uint8 straight alpha."""
    a = np.clip(premultiplied[..., 3:4], 0.0, 1.0)
    a8 = np.rint(a * 255.0)
    # a pixel whose alpha rounds to 0 carries no colour (else float dust turns into hues)
    rgb = np.where(a8 > 0, premultiplied[..., :3] / np.maximum(a, 1e-12), 0.0)
    out = np.concatenate([np.clip(np.rint(rgb * 255.0), 0, 255), a8], axis=-1)
    return out.astype(np.uint8)


def composite(dst: np.ndarray, src: np.ndarray, blend: str = "normal") -> None:
    """Composite premultiplied ``src`` onto premultiplied ``dst`` (both (..., 4) float,
    [0, 1]) in place, with the Cubism blend equations (``bunraku.rig.model.Layer.blend``):
    normal = over; additive: rgb += src rgb (clamped at 1, as a framebuffer is), alpha
    kept; multiply: rgb = src rgb · dst rgb + dst rgb · (1 - src alpha), alpha kept. Any
    other name (the Cubism 5.3 types the importer keeps by name only) composites as normal."""
    if blend == "additive":
        dst[..., :3] = np.minimum(dst[..., :3] + src[..., :3], 1.0)
    elif blend == "multiply":
        dst[..., :3] = src[..., :3] * dst[..., :3] + dst[..., :3] * (1.0 - src[..., 3:4])
    else:
        dst *= 1.0 - src[..., 3:4]
        dst += src


def downsample2(img: np.ndarray) -> np.ndarray:
    """2x2 box filter of an (2H, 2W, C) float image (the supersampling resolve)."""
    h, w = img.shape[0] // 2, img.shape[1] // 2
    a = img[: 2 * h, : 2 * w]
    return 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])


def composite_background(premultiplied: np.ndarray, color: tuple[int, int, int]) -> np.ndarray:
    """Premultiplied RGBA over an opaque colour -> premultiplied opaque RGBA."""
    bg = np.array(color, np.float32) / 255.0
    out = premultiplied.copy()
    out[..., :3] += (1.0 - premultiplied[..., 3:4]) * bg
    out[..., 3] = 1.0
    return out
