"""Writing frames: PNG, GIF / APNG / animated WebP (Pillow), MP4 / WebM (imageio-ffmpeg).

All writers take (H, W, 4) uint8 straight-alpha frames and write atomically
(``bunraku.fsio.atomic_file``). MP4 has no alpha: frames are put over ``background``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image

from bunraku.errors import UserError
from bunraku.fsio import atomic_file

STILL_FORMATS = {".png"}
ANIM_FORMATS = {".gif", ".apng", ".webp", ".mp4", ".webm"}
#: Frame rates: a frame lasts 1 ms to 10 s (APNG stores milliseconds in 16 bits).
MIN_FPS, MAX_FPS = 0.1, 1000.0


def check_fps(fps: float) -> None:
    """Raise UserError unless ``fps`` is a finite rate between MIN_FPS and MAX_FPS."""
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise UserError(f"--fps {fps:g}: must be between {MIN_FPS:g} and {MAX_FPS:g} frames per second")


def _over(frame: np.ndarray, background: tuple[int, int, int]) -> np.ndarray:
    a = frame[..., 3:4].astype(np.float32) / 255.0
    rgb = frame[..., :3].astype(np.float32) * a + np.array(background, np.float32) * (1 - a)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def write_png(frame: np.ndarray, path: str | Path, overwrite: bool = True) -> Path:
    """Write one frame as PNG; with ``overwrite`` off, refuse a file that exists when the
    write is committed."""
    path = Path(path)
    with atomic_file(path, overwrite) as tmp:
        Image.fromarray(frame).save(tmp, format="PNG")
    return path


def write_animation(frames: list[np.ndarray], path: str | Path, fps: float = 24.0,
                    background: tuple[int, int, int] = (255, 255, 255), overwrite: bool = True) -> Path:
    """Write a looping animation; the format follows the file extension. With
    ``overwrite`` off, refuse a file that exists when the write is committed."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in ANIM_FORMATS:
        raise UserError(f"{path}: unsupported animation format {ext!r} (use {', '.join(sorted(ANIM_FORMATS))})")
    if not frames:
        raise UserError(f"{path}: no frames to write")
    check_fps(fps)
    with atomic_file(path, overwrite) as tmp:
        ms = int(round(1000.0 / fps))
        if ext == ".gif":
            ims = [Image.fromarray(_over(f, background)).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
                   for f in frames]
            ims[0].save(tmp, format="GIF", save_all=True, append_images=ims[1:], duration=ms, loop=0, optimize=False)
        elif ext == ".apng":
            ims = [Image.fromarray(f) for f in frames]
            ims[0].save(tmp, format="PNG", save_all=True, append_images=ims[1:], duration=ms, loop=0)
        elif ext == ".webp":
            ims = [Image.fromarray(f) for f in frames]
            ims[0].save(tmp, format="WEBP", save_all=True, append_images=ims[1:], duration=ms, loop=0, lossless=True)
        else:
            _write_ffmpeg(frames, tmp, fps, background, ext)
    return path


def _write_ffmpeg(frames, tmp: Path, fps: float, background, ext: str) -> None:
    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    if ext == ".mp4":
        # yuv420p needs even sizes: pad by one transparent row/column when odd
        pw, ph = w + (w % 2), h + (h % 2)
        gen = imageio_ffmpeg.write_frames(
            str(tmp), (pw, ph), fps=fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
            quality=None, bitrate=None, macro_block_size=1,
            output_params=["-crf", "18", "-preset", "medium", "-fflags", "+bitexact", "-map_metadata", "-1"],
        )
        gen.send(None)
        for f in frames:
            rgb = _over(f, background)
            if (pw, ph) != (w, h):
                rgb = np.pad(rgb, ((0, ph - h), (0, pw - w), (0, 0)), mode="edge")
            gen.send(np.ascontiguousarray(rgb))
    else:
        gen = imageio_ffmpeg.write_frames(
            str(tmp), (w, h), fps=fps, codec="libvpx-vp9", pix_fmt_in="rgba", pix_fmt_out="yuva420p",
            quality=None, bitrate=None, macro_block_size=1,
            output_params=["-b:v", "0", "-crf", "30", "-row-mt", "1", "-threads", "2", "-auto-alt-ref", "0",
                           "-fflags", "+bitexact", "-map_metadata", "-1"],
        )
        gen.send(None)
        for f in frames:
            gen.send(np.ascontiguousarray(f))
    gen.close()
