"""Parameter loops: the paper's 24-frame Body/Face Angle X sweeps, for any parameter."""

from __future__ import annotations

import math

import numpy as np

from bunraku.errors import UserError
from bunraku.render.gl import Renderer, output_size
from bunraku.rig.model import Rig
from bunraku.rig.pose import Poser, UnknownParameterError

#: A loop keeps every frame in memory (RGBA, 4 bytes a pixel) until it is written.
MAX_LOOP_BYTES = 4 << 30
#: Most frames in one loop (seven minutes at 24 fps): the frame list is built before the
#: byte limit can be checked.
MAX_FRAMES = 10_000


def check_frames(frames: int) -> None:
    """UserError unless a loop of ``frames`` frames is 2 to ``MAX_FRAMES`` long."""
    if not 2 <= frames <= MAX_FRAMES:
        raise UserError(f"--frames {frames}: need 2 to {MAX_FRAMES:,}")


def loop_values(rig: Rig, param: str, frames: int = 24, base: dict[str, float] | None = None) -> list[dict[str, float]]:
    """One cycle rest -> max -> rest -> min -> rest of ``param`` (a sine in time, scaled to
    each side of the default separately, so asymmetric ranges reach both ends). ``frames``:
    2 to ``MAX_FRAMES``."""
    check_frames(frames)
    poser = Poser(rig)
    values = poser.values(base)
    if param not in values:
        raise UnknownParameterError(param, poser.param_ids)
    p = rig.parameter(param)
    out = []
    for k in range(frames):
        out.append({**values, param: float(p.towards(math.sin(2.0 * math.pi * k / frames)))})
    return out


def render_frames(rig: Rig, values_list: list[dict[str, float]], size: int | None = None, progress=None,
                  background: tuple[int, int, int] | None = None) -> list[np.ndarray]:
    """Render every pose in ``values_list`` (``Renderer.render``: straight RGBA, opaque over
    ``background`` when given); ``progress`` wraps the iterable (e.g. tqdm). UserError when
    the frames would not fit in ``MAX_LOOP_BYTES``."""
    w, h = output_size(rig, size)
    need = len(values_list) * w * h * 4
    if need > MAX_LOOP_BYTES:
        raise UserError(
            f"{len(values_list)} frames of {w}x{h} need {need / 2**30:.1f} GiB, above the limit of "
            f"{MAX_LOOP_BYTES / 2**30:g} GiB: use fewer --frames or a smaller --size"
        )
    r = Renderer(rig, size)
    try:
        it = progress(values_list) if progress else values_list
        return [r.render(v, background) for v in it]
    finally:
        r.release()
