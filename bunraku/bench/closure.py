"""Does the eye shut and the mouth open, as a viewer sees it (issues #24, #27).

Two figures on frames drawn at ``SIZE`` px (longer side) over white with a rig's own
textures and meshes, the other parameters at their neutral values
(``bunraku.animate.data.neutral_values``); a pixel *changes* when one RGB channel moves by
more than ``CHANGE_GATE`` 8-bit levels (the size and the gate are the pixel score's,
``bunraku.bench.pixels``):

- **iris left visible when shut**, per blink parameter (ParamEyeLOpen / ParamEyeROpen):
  the pixels the rig's iris layers of that eye (``eyes/iris_l`` / ``_r``) change, drawn
  against the same frame without them, at the shut key (0) as a fraction of those at
  rest. An artist's rig scores about 0; an eye whose iris stays on the closed lid about
  1. None where the iris layers change fewer than ``MIN_CHANGED`` pixels at rest.
- **mouth opening ratio**: at ParamMouthOpenY's maximum, the pixels that change from
  rest inside the mouth region (the artist's mouth-class layers' rest boxes, grown by
  half their size), ours over the artist's: 1 changes as much of the mouth's
  surroundings as the artist does, 0 nothing; above 1 is as often motion spread over
  the face (a chin and cheeks that move where the artist's stay) as a wider mouth. None
  without a mouth parameter or mouth layers.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from bunraku.animate.data import neutral_values
from bunraku.bench.pixels import CHANGE_GATE, MIN_CHANGED, SIZE
from bunraku.rig.model import Rig
from bunraku.rig.parameters import canonical_id

__all__ = ["mouth_opening_ratio", "mouth_region", "shut_iris"]

BLINKS = {"ParamEyeLOpen": "l", "ParamEyeROpen": "r"}


def _frames(rig: Rig, values_list: list[dict[str, float]], size: int, hide: set[str] = frozenset()) -> list[np.ndarray]:
    """The rig (its ``hide`` layers at opacity 0) drawn at each of ``values_list`` over
    white: (H, W, 3) int16 each, one renderer for them all."""
    from bunraku.render import Renderer

    if hide:
        rig = dataclasses.replace(rig, layers=[dataclasses.replace(l, opacity=0.0) if l.id in hide else l
                                               for l in rig.layers])
    r = Renderer(rig, size)
    try:
        return [r.render(v, (255, 255, 255))[..., :3].astype(np.int16) for v in values_list]
    finally:
        r.release()


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b).max(-1) > CHANGE_GATE


def _param(rig: Rig, cid: str):
    return next((p for p in rig.parameters if canonical_id(p.id) == cid), None)


def shut_iris(rig: Rig, size: int = SIZE) -> dict[str, float | None]:
    """{canonical blink parameter the rig has: the fraction of its iris left visible
    when shut} (module docstring)."""
    neutral = neutral_values(rig)
    eyes = {cid: (p, side) for cid, side in BLINKS.items() if (p := _param(rig, cid)) is not None}
    values = [neutral] + [{**neutral, p.id: p.clamp(0.0)} for p, _ in eyes.values()]
    drawn = _frames(rig, values, size)
    out: dict[str, float | None] = {}
    for k, (cid, (_, side)) in enumerate(eyes.items(), start=1):
        irises = {l.id for l in rig.layers if l.cls == f"eyes/iris_{side}"}
        if not irises:
            out[cid] = None
            continue
        bare = _frames(rig, [values[0], values[k]], size, irises)
        seen = [int(_changed(drawn[0], bare[0]).sum()), int(_changed(drawn[k], bare[1]).sum())]
        out[cid] = seen[1] / seen[0] if seen[0] >= MIN_CHANGED else None
    return out


def mouth_region(rig: Rig, shape: tuple[int, int]) -> np.ndarray | None:
    """(H, W) bool in the frame of ``shape`` (a frame of ``rig``): the mouth-class layers'
    rest boxes grown by half their size; None without mouth layers."""
    boxes = [l.box for l in rig.layers if l.cls.startswith("mouth/")]
    if not boxes:
        return None
    s = shape[1] / rig.canvas.width
    x0 = min(b[0] for b in boxes)
    y0 = min(b[1] for b in boxes)
    x1 = max(b[0] + b[2] for b in boxes)
    y1 = max(b[1] + b[3] for b in boxes)
    gx, gy = (x1 - x0) / 2.0, (y1 - y0) / 2.0
    out = np.zeros(shape, bool)
    out[max(0, int((y0 - gy) * s)):max(0, int(np.ceil((y1 + gy) * s))),
        max(0, int((x0 - gx) * s)):max(0, int(np.ceil((x1 + gx) * s)))] = True
    return out


def mouth_opening_ratio(ours: Rig, artist: Rig, size: int = SIZE) -> float | None:
    """Pixels ParamMouthOpenY's maximum changes in the artist's mouth region, ours over
    the artist's (module docstring); the two rigs' frames must have the same shape."""
    pa, po = _param(artist, "ParamMouthOpenY"), _param(ours, "ParamMouthOpenY")
    if pa is None or po is None:
        return None
    na, no = neutral_values(artist), neutral_values(ours)
    rest_a, key_a = _frames(artist, [na, {**na, pa.id: pa.max}], size)
    region = mouth_region(artist, rest_a.shape[:2])
    if region is None:
        return None
    rest_o, key_o = _frames(ours, [no, {**no, po.id: po.max}], size)
    if rest_o.shape != rest_a.shape:
        raise ValueError(f"frames differ in size: {rest_o.shape} against {rest_a.shape}")
    theirs = int((_changed(rest_a, key_a) & region).sum())
    if theirs < MIN_CHANGED:
        return None
    return int((_changed(rest_o, key_o) & region).sum()) / theirs
