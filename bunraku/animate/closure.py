"""A blink built from the eye's own geometry: the keypose of ParamEyeLOpen / ParamEyeROpen
at 0 (shut) for the layers of one eye, from their rest meshes and classes alone.

What an artist's rig does at a blink, and what a learned field does not reliably do
(the lids stop short, the white squashes part way; ``docs/stage2.md``): the upper lid
comes down onto the lower one along the eye's *closing line*, and the white, iris and
highlights vanish under it. Here:

- the eye's box is its whites' rest extent, frame units, y down; an eye with no white
  layer is left to the model (its lashes alone do not say where the eye opens: on the
  one corpus character drawn so, the lids came down across the cheek);
- the closing line is horizontal at the top of the lower lash (the lash layers whose
  centre lies below the eye's middle), else at ``CLOSE_AT`` of the box's height;
- every white and iris vertex goes straight down or up onto the closing line: their
  triangles collapse to zero area, so nothing of them shows;
- every lash vertex above the eye's middle comes down by the distance from the box's
  top to the closing line, times ``1 - t²`` (t the vertex's horizontal position from the
  box's centre, -1 and 1 at the box's corners, clipped): the lid's middle meets the line
  and its corners stay where they are, as an anime lid closes in a downward arc. Lash
  vertices below the middle (the lower lid) stay.

Any other layer's keypose is left to the model.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CLOSE_AT", "EYE_PARAMS", "eye_closure"]

#: Canonical blink parameter -> the side suffix of its eye's subclasses.
EYE_PARAMS = {"ParamEyeLOpen": "l", "ParamEyeROpen": "r"}
#: Without a lower lash, the closing line lies this far down the eye's box.
CLOSE_AT = 0.8


def eye_closure(vertices: np.ndarray, starts: np.ndarray, cls: list[str], side: str) -> np.ndarray | None:
    """(V, 2) float32 offsets, frame units, that shut the ``side`` ("l" or "r") eye from
    the rest ``vertices`` (V, 2), frame units, all layers concatenated at ``starts``
    (L+1,) with subclasses ``cls``; zero on every layer outside that eye. None when the
    character has no eye white on that side."""
    v = np.asarray(vertices, np.float64)
    layers = {k: [i for i, c in enumerate(cls) if c == f"eyes/{k}_{side}" and starts[i + 1] > starts[i]]
              for k in ("white", "iris", "lash")}
    if not layers["white"]:
        return None
    pts = np.concatenate([v[starts[i]:starts[i + 1]] for i in layers["white"]])
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    middle = (y0 + y1) / 2.0
    lower = [i for i in layers["lash"] if v[starts[i]:starts[i + 1], 1].mean() > middle]
    if lower:
        close = float(np.clip(min(v[starts[i]:starts[i + 1], 1].min() for i in lower), middle, y1))
    else:
        close = y0 + CLOSE_AT * (y1 - y0)
    out = np.zeros_like(v)
    for i in layers["white"] + layers["iris"]:
        a, b = starts[i], starts[i + 1]
        out[a:b, 1] = close - v[a:b, 1]
    cx, half = (x0 + x1) / 2.0, max((x1 - x0) / 2.0, 1e-9)
    for i in layers["lash"]:
        a, b = starts[i], starts[i + 1]
        t = np.clip((v[a:b, 0] - cx) / half, -1.0, 1.0)
        above = v[a:b, 1] < middle
        out[a:b, 1] = np.where(above, (close - y0) * (1.0 - t * t), 0.0)
    return out.astype(np.float32)


def with_eye_closure(vertices: np.ndarray, starts: np.ndarray, cls: list[str], param: str,
                     offsets: np.ndarray) -> np.ndarray:
    """``offsets`` (V, 2), frame units, of canonical ``param`` at its shut key with the
    layers of that eye (white, iris, lash) replaced by ``eye_closure`` and those of the
    other eye held still (one eye's blink does not move the other); unchanged for a
    parameter that is not a blink or a character without that eye."""
    side = EYE_PARAMS.get(param)
    shut = eye_closure(vertices, starts, cls, side) if side else None
    if shut is None:
        return offsets
    other = "r" if side == "l" else "l"
    out = np.array(offsets, np.float32, copy=True)
    for i, c in enumerate(cls):
        part = c.split("/")[-1]
        if part in (f"white_{side}", f"iris_{side}", f"lash_{side}"):
            out[starts[i]:starts[i + 1]] = shut[starts[i]:starts[i + 1]]
        elif part in (f"white_{other}", f"iris_{other}", f"lash_{other}"):
            out[starts[i]:starts[i + 1]] = 0.0
    return out
