"""Face features ride the face on a head turn.

In an artist's rig the eyes, brows, mouth and blush sit inside the face's deformer: on
a head turn they move with the skin under them, so no seam opens between a feature and
the face it is drawn on. A field predicted layer by layer does not know that: each
feature drifts on its own. Where the layers are Stage 1's (a flat illustration, whose
hidden parts are only guessed) the drift shows: eyes break apart, the whites' completed
edges stick out past the lashes, smears of skin follow the mouth.

For the head-turn parameters (``HEAD_TURNS``), every rider layer (``RIDERS``) lying
inside the face skin (``INSIDE`` of its rest vertices within the skin layers' rest
footprint) takes the skin's displacement at its own vertices (barycentric in the skin
mesh, inverse-distance weighted just outside it: ``bunraku.mesh.transfer``), so the face
and what is drawn on it move as one sheet. Other layers and parameters are untouched.
That gives up the features' own parallax over the face: on artist layers (the 21
third-party files, head turns) it costs 0.007 of direction cosine and changes the pixel
score by +0.002, which is why the pipeline applies it to Stage 1 layers only
(``docs/stage1.md``).

Frames: vertices and offsets in shared frame units.
"""

from __future__ import annotations

import numpy as np

from bunraku.mesh.transfer import barycentric_locate, transfer_displacements

__all__ = ["HEAD_TURNS", "INSIDE", "RIDERS", "face_follow", "riders"]

#: Canonical parameters whose keyposes the face features follow the face in.
HEAD_TURNS = ("ParamAngleX", "ParamAngleY", "ParamAngleZ")
#: Subclass prefixes of the layers drawn on the face.
RIDERS = ("eyes/", "mouth/", "face/cheek")
#: A rider follows when at least this share of its rest vertices lies on the skin.
INSIDE = 0.8


def riders(vertices: np.ndarray, starts: np.ndarray, cls: list[str],
           triangles: list[np.ndarray]) -> tuple[list[int], list[int]]:
    """(skin layer indices, rider layer indices): the ``face/skin`` layers, and the
    ``RIDERS`` layers with ``INSIDE`` of their rest ``vertices`` (V, 2) frame units inside
    the skin's rest footprint. ``triangles``: per layer, its (M, 3) indices into its own
    vertices. No skin: ([], [])."""
    skin = [i for i, c in enumerate(cls) if c == "face/skin" and len(triangles[i]) and starts[i + 1] > starts[i]]
    if not skin:
        return [], []
    sv, st = _skin_mesh(vertices, starts, skin, triangles)
    out = []
    for i, c in enumerate(cls):
        if not c.startswith(RIDERS) or starts[i + 1] == starts[i]:
            continue
        owner, _ = barycentric_locate(sv, st, vertices[starts[i]:starts[i + 1]])
        if (owner >= 0).mean() >= INSIDE:
            out.append(i)
    return skin, out


def _skin_mesh(vertices, starts, skin, triangles) -> tuple[np.ndarray, np.ndarray]:
    vs, ts, n = [], [], 0
    for i in skin:
        vs.append(vertices[starts[i]:starts[i + 1]])
        ts.append(np.asarray(triangles[i], np.int64) + n)
        n += starts[i + 1] - starts[i]
    return np.concatenate(vs).astype(np.float64), np.concatenate(ts)


def face_follow(vertices: np.ndarray, starts: np.ndarray, cls: list[str], triangles: list[np.ndarray],
                keyposes: list[tuple[str, np.ndarray]]) -> list[np.ndarray]:
    """For each ``(param, offsets)`` of ``keyposes`` (offsets (V, 2) frame units, one
    keypose of ``param``, all layers concatenated at ``starts``): the offsets with the
    face's riders following the skin (module docstring), a copy, unchanged unless
    ``param`` is a head turn and the face has skin and riders. The riders are found, and
    each one located in the skin mesh, once for all the keyposes. ``vertices``: (V, 2)
    rest positions, frame units; ``cls`` per layer subclasses; ``triangles`` per layer
    (M, 3) indices into its own vertices."""
    out = [np.array(off, np.float32, copy=True) for _, off in keyposes]
    turns = [k for k, (param, _) in enumerate(keyposes) if param in HEAD_TURNS]
    if not turns:
        return out
    v = np.asarray(vertices, np.float64)
    skin, ride = riders(v, starts, cls, triangles)
    if not ride:
        return out
    sv, st = _skin_mesh(v, starts, skin, triangles)
    s_off = np.stack([np.concatenate([out[k][starts[i]:starts[i + 1]] for i in skin]) for k in turns])
    for i in ride:
        a, b = starts[i], starts[i + 1]
        carried = transfer_displacements(sv, st, s_off.astype(np.float64), v[a:b]).astype(np.float32)
        for j, k in enumerate(turns):
            out[k][a:b] = carried[j]
    return out
