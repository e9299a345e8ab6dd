"""Holes a pose opens: where a rig leaves the character transparent at a key (issue #26).

Two figures per (parameter, key), both as a fraction of the character's area at rest
(pixels with alpha >= ``ALPHA_GATE`` in the reference rig's neutral frame), both on frames
drawn at ``SIZE`` px (longer side) with the rigs' own textures and meshes:

- **hole**: pixels the artist's rig covers at that key and ours leaves transparent. It
  needs the artist's rig, and it also charges a silhouette that moves differently from
  the artist's (so compare it between decompositions driven by the same Stage 2).
- **tear**: pixels our rig covers at rest, leaves transparent at the key, and that are
  enclosed by what it still covers (a gap that opened inside the character, such as a
  face pulling away from the hair in front of it). It needs no artist, so it measures
  any rig.

Keys are each parameter's minimum and maximum (those that differ from its neutral
value), the other parameters neutral (``bunraku.animate.data.neutral_values``).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from bunraku.animate.data import neutral_values
from bunraku.rig.model import Rig
from bunraku.rig.parameters import VOCAB_8, canonical_id

__all__ = ["ALPHA_GATE", "SIZE", "hole_fraction", "rig_holes", "tear_fraction"]

#: Render size (longer side, px) of every frame scored.
SIZE = 512
#: A pixel is covered when its alpha is at least this (in [0, 1]).
ALPHA_GATE = 0.5


def hole_fraction(ours_alpha: np.ndarray, artist_alpha: np.ndarray, area_px: int) -> float:
    """Pixels ``artist_alpha >= ALPHA_GATE`` where ``ours_alpha < ALPHA_GATE``, over
    ``area_px``. Alphas: (H, W) in [0, 1], the same frame."""
    if ours_alpha.shape != artist_alpha.shape:
        raise ValueError(f"frames differ in size: {ours_alpha.shape} against {artist_alpha.shape}")
    return float(((artist_alpha >= ALPHA_GATE) & (ours_alpha < ALPHA_GATE)).sum()) / max(int(area_px), 1)


def tear_fraction(key_alpha: np.ndarray, rest_alpha: np.ndarray, area_px: int) -> float:
    """Pixels covered in ``rest_alpha`` and uncovered in ``key_alpha`` that the covered
    pixels of ``key_alpha`` enclose (8-connected holes of its covered set), over
    ``area_px``. Alphas: (H, W) in [0, 1], the same frame."""
    covered = key_alpha >= ALPHA_GATE
    enclosed = ndimage.binary_fill_holes(covered) & ~covered
    return float((enclosed & (rest_alpha >= ALPHA_GATE)).sum()) / max(int(area_px), 1)


def _keys(rig: Rig, params: list[str]) -> list[tuple[str, str, float]]:
    """(canonical id, the rig's own id, value) for each end of each parameter in
    ``params`` that the rig has and that differs from its neutral value."""
    neutral = neutral_values(rig)
    out = []
    for p in rig.parameters:
        cid = canonical_id(p.id)
        if cid not in params:
            continue
        for v in (p.min, p.max):
            if abs(v - neutral[p.id]) > 1e-9:
                out.append((cid, p.id, float(v)))
    return out


def rig_holes(ours: Rig, artist: Rig | None = None, params: list[str] | None = None,
              size: int = SIZE) -> dict:
    """Hole and tear fractions of ``ours`` at every key of ``params`` (canonical ids;
    default the paper's 8) it has; with ``artist`` (a rig of the same character whose
    frames at ``size`` have the same shape: same canvas aspect) hole is scored against it
    at the artist's key values, else hole is None. ``{"per_key": [{"param", "key",
    "hole", "tear"}], "hole": mean or None, "tear": mean}``; means over keys, 0 with no
    keys."""
    from bunraku.render import Renderer

    params = list(params) if params is not None else list(VOCAB_8)
    ref = artist if artist is not None else ours
    keys = _keys(ref, params)
    own_ids = {canonical_id(p.id): p for p in ours.parameters}
    r_ours = Renderer(ours, size)
    r_art = Renderer(artist, size) if artist is not None else None
    try:
        n_ours, n_art = neutral_values(ours), (neutral_values(artist) if artist is not None else None)
        rest_ours = r_ours.render(n_ours)[..., 3] / 255.0
        rest_ref = r_art.render(n_art)[..., 3] / 255.0 if r_art is not None else rest_ours
        if rest_ours.shape != rest_ref.shape:
            raise ValueError(f"frames differ in size: {rest_ours.shape} against {rest_ref.shape}")
        area = int((rest_ref >= ALPHA_GATE).sum())
        rows = []
        for cid, pid, value in keys:
            mine = own_ids.get(cid)
            if mine is None:
                continue
            key_ours = r_ours.render({**n_ours, mine.id: mine.clamp(value)})[..., 3] / 255.0
            hole = None
            if r_art is not None:
                key_art = r_art.render({**n_art, pid: value})[..., 3] / 255.0
                hole = hole_fraction(key_ours, key_art, area)
            rows.append({"param": cid, "key": value, "hole": hole,
                         "tear": tear_fraction(key_ours, rest_ours, area)})
    finally:
        r_ours.release()
        if r_art is not None:
            r_art.release()
    holes = [r["hole"] for r in rows if r["hole"] is not None]
    return {"per_key": rows,
            "hole": float(np.mean(holes)) if holes else (0.0 if artist is not None else None),
            "tear": float(np.mean([r["tear"] for r in rows])) if rows else 0.0}
