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
- every vertex of an upper lash layer (one whose centre lies above the eye's middle)
  comes down by the distance, in its column, from the white's upper contour to the
  closing line (the contour read as the highest white vertex in each of
  ``CONTOUR_BANDS`` column bands, smoothed by a least-squares parabola through them and
  held at the eye's side edges): the lid's lower edge, which follows that contour,
  lands on the line, so the eye shuts in a line where the white was; where the white's
  corners already lie near the line, the lid's corners hardly move. The whole layer
  moves by its columns, so a lid whose corners dip below the middle does not tear. The
  lower lash layers stay.

Any other layer's keypose is left to the model.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CLOSE_AT", "EYE_PARAMS", "eye_closure"]

#: Canonical blink parameter -> the side suffix of its eye's subclasses.
EYE_PARAMS = {"ParamEyeLOpen": "l", "ParamEyeROpen": "r"}
#: Without a lower lash, the closing line lies this far down the eye's box.
CLOSE_AT = 0.8
#: Column bands across the eye in which the white's upper contour is read.
CONTOUR_BANDS = 12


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
    # the white's upper contour: per column band, its highest vertex; the lid's lower edge
    # follows it, and shutting brings that contour down onto the closing line
    edges = np.linspace(x0, x1, CONTOUR_BANDS + 1)
    band = np.clip(np.searchsorted(edges, pts[:, 0], side="right") - 1, 0, CONTOUR_BANDS - 1)
    cols = [tuple(pts[band == k][np.argmin(pts[band == k, 1])]) for k in range(CONTOUR_BANDS)
            if (band == k).any()]
    col_x, col_top = (np.array(c) for c in zip(*cols))
    # a smooth arch through the band tops: a generated mesh's vertices sample the contour
    # unevenly, and a lid shifted by a jagged contour lands as a zigzag
    if len(col_x) >= 3:
        arch = np.polynomial.Polynomial.fit(col_x, col_top, 2)
    else:
        arch = lambda x: np.interp(x, col_x, col_top)  # noqa: E731
    for i in layers["lash"]:
        if i in lower:
            continue
        a, b = starts[i], starts[i + 1]
        # the whole upper lid moves by its column's reach: a lid whose corners dip below
        # the middle is not torn apart there (its corners hardly move anyway)
        x = np.clip(v[a:b, 0], x0, x1)
        out[a:b, 1] = np.maximum(close - arch(x), 0.0)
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
