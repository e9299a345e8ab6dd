"""Input size limits shared by every Stage 1 reader."""

from __future__ import annotations

from bunraku.errors import UserError

# 4096 x 4096. Per layer the readers hold canvas-sized RGBA buffers (float32 while
# compositing: 16 B a pixel, 256 MiB at this size); a 40-layer PSD above this would need
# gigabytes. Pillow's own decompression-bomb guard (~179 MP) stays on beneath this.
MAX_PIXELS = 4096 * 4096


def check_size(path: str, width: int, height: int) -> None:
    """Raise ``UserError`` for an empty or over-large canvas (pixels)."""
    if width < 2 or height < 2:
        raise UserError(f"{path}: the image is {width}x{height} pixels; at least 2x2 is needed")
    if width * height > MAX_PIXELS:
        raise UserError(
            f"{path}: the image is {width}x{height} = {width * height:,} pixels, above the "
            f"limit of {MAX_PIXELS:,} (4096x4096); scale it down first"
        )
