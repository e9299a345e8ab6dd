"""The one image reader: every file or in-memory image the tool decodes goes through
:func:`read_rgba`, so one pixel limit and one set of one-line errors hold everywhere.

The header is read first and the size checked before any pixel is decoded, so a tiny
file that claims 60000x60000 pixels costs nothing (a decompression bomb is refused, not
allocated).
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from bunraku.errors import UserError

#: 4096 x 4096 pixels. Readers hold canvas-sized RGBA buffers (float32 while compositing:
#: 16 B a pixel, 256 MiB at this size); a many-layer input above it needs gigabytes.
MAX_PIXELS = 4096 * 4096


def check_size(what: str, width: int, height: int, max_pixels: int = MAX_PIXELS, min_side: int = 2) -> None:
    """Raise ``UserError`` for an image smaller than ``min_side`` a side or over
    ``max_pixels`` (sizes in pixels)."""
    if width < min_side or height < min_side:
        raise UserError(f"{what}: the image is {width}x{height} pixels; at least {min_side}x{min_side} is needed")
    if width * height > max_pixels:
        side = int(max_pixels ** 0.5)
        raise UserError(
            f"{what}: the image is {width}x{height} = {width * height:,} pixels, above the "
            f"limit of {max_pixels:,} ({side}x{side}); scale it down first"
        )


def read_rgba(source: str | Path | bytes, what: str | None = None, max_pixels: int = MAX_PIXELS,
              min_side: int = 2) -> np.ndarray:
    """Decode an image file (or its bytes) to an (h, w, 4) uint8 RGBA array.

    ``what`` names the image in errors (default: the path). Raises ``UserError`` with one
    line for an unreadable, truncated, empty or over-large image; warnings from the decoder
    are not printed."""
    name = what or str(source)
    fp = io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else source
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(fp) as im:
                w, h = im.size
                check_size(name, w, h, max_pixels, min_side)
                if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                    # 16-bit greyscale: scale to 8 bits rather than clip
                    a = np.asarray(im, dtype=np.float64)
                    grey = np.clip(a / 257.0 if a.max() > 255 else a, 0, 255).round().astype(np.uint8)
                    return np.dstack([grey, grey, grey, np.full_like(grey, 255)])
                return np.array(im.convert("RGBA"), dtype=np.uint8)
    except UserError:
        raise
    except FileNotFoundError:
        raise UserError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise UserError(f"{name}: is a folder, not an image") from None
    except Image.DecompressionBombError:
        raise UserError(f"{name}: the image claims more pixels than the limit of {max_pixels:,}") from None
    except MemoryError:
        raise UserError(f"{name}: the image is too large to decode in memory") from None
    except (OSError, ValueError, SyntaxError, EOFError, Image.UnidentifiedImageError) as e:
        detail = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"{name}: not a readable image ({detail})") from None
