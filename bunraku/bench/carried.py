"""Stage 2's vertex metrics on a made rig (a Stage 1 stack's), against the artist's field
carried over to its vertices (issue #27).

A made layer has no artist displacement of its own: Stage 1 cut it from a picture. But
every point of the picture belongs to one of the artist's drawables, the front-most one
drawn there at rest, and that drawable's keyposes say how the artist moves the point. So
each vertex of the made rig takes, at every keypose of the artist's rig
(``bunraku.animate.data.rig_records``: from the neutral pose), the displacement of the
drawable that owns its point, interpolated in that drawable's rest mesh (barycentric
inside it, inverse-distance weighted just outside: ``bunraku.mesh.transfer``). The owning
drawable is read where the made layer itself shows: a vertex in a layer's completed,
hidden part (a face under its fringe) takes the drawable at the nearest pixel the layer
shows at rest, and a point on no drawable the nearest owned point's. The made rig's own keyposes (what ``bunraku rig`` wrote:
the model, the built blink, the structural keys) are then scored against that field with
the paper's cosine and magnitude ratio (``bunraku.bench.stage2``), exactly as a rig's
Stage 2 is scored on artist layers.

The artist's and the made rig's canvases must have the same aspect (the made rig was cut
from the artist's rig drawn whole): their shared [-1, 1] frames then coincide.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from bunraku.animate.data import Character, Record, character_from_rig, neutral_values, neutral_vertices, rig_records
from bunraku.mesh.transfer import transfer_displacements
from bunraku.rig.model import Rig
from bunraku.rig.parameters import canonical_id
from bunraku.rig.pose import Poser

__all__ = ["OwnKeys", "carried_character", "owner_map"]


def owner_map(rig: Rig) -> np.ndarray:
    """(H, W) int canvas pixels: the index of the front-most layer whose rest texture
    (at its box) has alpha >= 128 there, -1 where none; layers hidden at rest (opacity 0)
    own nothing."""
    h, w = rig.canvas.height, rig.canvas.width
    out = np.full((h, w), -1, np.int64)
    for i, l in enumerate(rig.layers):
        if l.opacity <= 0.0:
            continue
        x, y, bw, bh = l.box
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + bw, w), min(y + bh, h)
        if x1 <= x0 or y1 <= y0:
            continue
        on = l.texture[y0 - y:y1 - y, x0 - x:x1 - x, 3] >= 128
        out[y0:y1, x0:x1][on] = i
    return out


def carried_character(artist: Rig, made: Rig, name: str, params: list[str] | None = None) -> Character:
    """``made`` as a Character (its neutral pose as the rest geometry, no features) whose
    records are ``artist``'s keyposes (canonical ids; only ``params`` when given) carried
    over to its vertices (module docstring)."""
    if abs(artist.canvas.width * made.canvas.height - made.canvas.width * artist.canvas.height) > max(
            artist.canvas.width, artist.canvas.height):
        raise ValueError("the made rig's canvas has another aspect than the artist's")
    c = character_from_rig(made, name, np.zeros((len(made.layers), 0), np.float32), with_records=True)
    records = rig_records(artist, params)
    if not records:
        return c
    owner = owner_map(artist)
    owned = owner >= 0
    if not owned.any():
        return c
    # every artist pixel's owner, the nearest owned pixel's where none draws
    _, (iy, ix) = ndimage.distance_transform_edt(~owned, return_indices=True)
    owner = owner[iy, ix]
    # a made layer stands for the drawables under what it shows: each of its vertices
    # takes the owner at the nearest pixel the layer itself shows at rest (a vertex in
    # the completed, hidden part of a face is the face's, not the fringe's over it)
    shown = owner_map(made)
    scale = artist.canvas.width / made.canvas.width
    who = np.zeros(len(c.vertices), np.int64)
    made_px = made.canvas.to_pixels(c.vertices)
    for li in range(len(made.layers)):
        a, b = c.starts[li], c.starts[li + 1]
        if b == a:
            continue
        mine = shown == li
        p = np.round(made_px[a:b]).astype(np.int64)
        p[:, 0] = p[:, 0].clip(0, made.canvas.width - 1)
        p[:, 1] = p[:, 1].clip(0, made.canvas.height - 1)
        if mine.any():
            _, (my, mx) = ndimage.distance_transform_edt(~mine, return_indices=True)
            p = np.stack([mx[p[:, 1], p[:, 0]], my[p[:, 1], p[:, 0]]], 1)
        q = np.minimum((p * scale).astype(np.int64), [artist.canvas.width - 1, artist.canvas.height - 1])
        who[a:b] = owner[q[:, 1], q[:, 0]]
    rest = neutral_vertices(artist)
    starts = artist.vertex_starts()
    offsets = np.stack([r.offsets for r in records])  # (R, V_artist, 2)
    carried = np.zeros((len(records), len(c.vertices), 2), np.float32)
    for o in np.unique(who):
        mine = who == o
        a, b = starts[o], starts[o + 1]
        carried[:, mine] = transfer_displacements(rest[o], artist.layers[o].mesh.triangles, offsets[:, a:b],
                                                  c.vertices[mine])
    c.records = [Record(r.param, r.q, r.qbar, carried[k]) for k, r in enumerate(records)]
    return c


class OwnKeys:
    """A rig's own keyposes as a predictor (``predict(character, record)``): the offsets
    of every vertex (shared frame units, from the neutral pose) with the record's
    parameter at the record's key value, clamped to the rig's range. ``vocab``: the
    canonical ids of the parameters the rig has (others are not scored)."""

    def __init__(self, rig: Rig):
        self.poser = Poser(rig)
        self.neutral = neutral_values(rig)
        self.rest = np.concatenate(self.poser(self.neutral).vertices)
        self.params = {canonical_id(p.id): p for p in rig.parameters}
        self.vocab = list(self.params)

    def predict(self, c: Character, r: Record) -> np.ndarray:
        p = self.params[r.param]
        posed = np.concatenate(self.poser({**self.neutral, p.id: p.clamp(r.q)}).vertices)
        return (posed - self.rest).astype(np.float32)
