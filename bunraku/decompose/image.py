"""Reading and checking a flat input image (file or array) for Stage 1."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from bunraku.decompose.limits import MAX_PIXELS, check_size
from bunraku.errors import UserError


def read_image(path: str | Path) -> tuple[np.ndarray, list[str]]:
    """An image file as (H, W, 4) uint8 straight alpha plus notes for the user.

    Grayscale, palette and 16-bit images are converted to RGB; CMYK is converted with
    Pillow's plain (not colour-managed) transform and noted; an alpha channel is kept
    (transparent pixels are then not character); an animation gives its first frame.
    The size is checked from the header before any pixel is decoded (``MAX_PIXELS``);
    Pillow's decompression-bomb guard stays on."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such file")
    notes: list[str] = []
    try:
        with warnings.catch_warnings():
            # Pillow warns above ~89 MP and raises above ~179 MP; our limit is lower.
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(p) as im:
                check_size(str(p), *im.size)
                if getattr(im, "n_frames", 1) > 1:
                    notes.append(f"{p.name}: has {im.n_frames} frames; using the first")
                im.load()
                rgba = _to_rgba(im, p.name, notes)
    except UserError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise UserError(f"{p}: the image is too large to decode safely ({e})") from None
    except UnidentifiedImageError as e:
        raise UserError(f"{p}: not a readable image ({e})") from None
    except (OSError, ValueError, SyntaxError) as e:
        raise UserError(f"{p}: not a readable image ({type(e).__name__}: {e})") from None
    return rgba, notes


def _to_rgba(im: Image.Image, name: str, notes: list[str]) -> np.ndarray:
    mode = im.mode
    if mode == "CMYK":
        notes.append(f"{name}: CMYK image converted to RGB without colour management")
        im = im.convert("RGB")
    elif mode in ("I;16", "I;16B", "I;16L", "I"):
        # 16-bit grayscale: scale to 8 bits before Pillow's convert, which would clip.
        a = np.asarray(im, dtype=np.float64)
        top = 65535.0 if a.max() > 255 else 255.0
        im = Image.fromarray(np.round(a / top * 255).astype(np.uint8))
        notes.append(f"{name}: 16-bit grayscale converted to 8-bit RGB")
    elif mode == "F":
        raise UserError(f"{name}: floating-point images are not supported; save it as 8-bit PNG")
    if mode in ("L", "LA", "1", "I;16", "I;16B", "I;16L", "I"):
        notes.append(f"{name}: grayscale image; layers will be gray")
    if mode == "P" and "transparency" in im.info:
        im = im.convert("RGBA")
    return np.array(im.convert("RGBA"))


def as_rgba(image: np.ndarray, where: str = "image") -> np.ndarray:
    """An array (H, W) gray, (H, W, 3) RGB or (H, W, 4) RGBA, uint8 or float in [0, 1],
    as (H, W, 4) uint8 straight alpha."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise UserError(f"{where}: expected an (H, W), (H, W, 3) or (H, W, 4) array, got {a.shape}")
    check_size(where, a.shape[1], a.shape[0])
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.floating) or not np.isfinite(a).all() \
                or a.min() < 0 or a.max() > 1:
            raise UserError(f"{where}: expected uint8 or float values in [0, 1], got {a.dtype}")
        a = np.round(a * 255).astype(np.uint8)
    if a.shape[2] == 3:
        a = np.concatenate([a, np.full(a.shape[:2] + (1,), 255, np.uint8)], axis=2)
    return np.ascontiguousarray(a)


__all__ = ["MAX_PIXELS", "as_rgba", "read_image"]
