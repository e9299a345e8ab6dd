"""Keyposes built from the layers' classes and rest geometry, for standard parameters
Stage 2 does not predict: eye gaze, brow height, breath and the body's forward lean.

Stage 2's checkpoint predicts the paper's 8 parameters. A VTuber's runtime also maps
face tracking to ParamEyeBallX/Y and ParamBrowLY/RY and idles on ParamBreath; a made
rig without them leaves the eyes staring and the brows frozen. In a real rig each is a
simple, rigid move of a few layer groups, the same from one character to the next, so
here it is built, not learned:

- **ParamEyeBallX / ParamEyeBallY** (gaze): each eye's iris layers (``eyes/iris_{s}``,
  highlights included) translate inside that eye's whites, by ``GAZE_X`` of the whites'
  width / ``GAZE_Y`` of their height at ±1; +X looks to image right, +Y up. The irises are clipped to the whites (``bunraku.animate.clipping``), so they
  never leave the eye. An eye with no white gets no gaze.
- **ParamBrowLY / ParamBrowRY**: the brow layers of that side move up by ``BROW_Y`` of
  the face's height at +1, down at -1.
- **ParamBreath** (0 to 1) and **ParamBodyAngleY** (-10 to 10): the head (hair, face,
  eyes, mouth, head accessories) rises by ``BREATH`` / ``BODY_Y`` of the face's height at
  the maximum (the minimum mirrors it); the torso and arms rise by that amount times
  their height above the torso's bottom as a fraction of the torso's, so the chest
  lifts and the waist stays; the lower body stays.

The constants are the medians of the artists' own keyposes over the 63 corpus models
(22 Dec 2026, classes from names): how far, not which way; which way is the structure.
Frames: every vertex and offset is in the shared frame (y down).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from bunraku.rig.model import Parameter, Rig, Track
from bunraku.rig.parameters import STANDARD

__all__ = ["BODY_Y", "BREATH", "BROW_Y", "GAZE_X", "GAZE_Y", "STRUCTURAL_PARAMS", "max_pose", "offsets_at",
           "with_structural_keyposes"]

#: Gaze reach at ±1 as a fraction of the eye whites' width (x) and height (y). Not of the
#: slack the iris has inside them: an iris is often drawn taller than its white (the clip
#: cuts it), and artists move it up and down all the same.
GAZE_X = 0.058
GAZE_Y = 0.038
#: Brow rise at +1, as a fraction of the face's height.
BROW_Y = 0.037
#: Head rise at the breath's maximum and at the body's full forward lean, fraction of the face's height.
BREATH = 0.0085
BODY_Y = 0.056

STRUCTURAL_PARAMS = ("ParamEyeBallX", "ParamEyeBallY", "ParamBrowLY", "ParamBrowRY", "ParamBreath", "ParamBodyAngleY")
_HEAD = ("hair", "face", "eyes", "mouth", "head_accessory")
_TORSO = ("torso", "arms")


def _extent(vertices: np.ndarray, starts: np.ndarray, which: list[int]) -> tuple[np.ndarray, np.ndarray] | None:
    pts = [vertices[starts[i]:starts[i + 1]] for i in which if starts[i + 1] > starts[i]]
    if not pts:
        return None
    p = np.concatenate(pts)
    return p.min(axis=0), p.max(axis=0)


def max_pose(param: str, vertices: np.ndarray, starts: np.ndarray, cls: list[str],
             movable: np.ndarray | None = None) -> np.ndarray | None:
    """(V, 2) float64 offsets, shared frame, of ``param`` at its standard maximum for the
    rest ``vertices`` (V, 2), all layers concatenated at ``starts`` (L+1,) with subclasses
    ``cls``; layers where ``movable`` (L,) bool is False stay. None when the character
    has nothing this parameter moves (no eye white, no brow, no face)."""
    v = np.asarray(vertices, np.float64)
    n = len(cls)
    movable = np.ones(n, bool) if movable is None else np.asarray(movable, bool)
    out = np.zeros_like(v)
    group = [c.split("/")[0] for c in cls]
    face = _extent(v, starts, [i for i in range(n) if cls[i] == "face/skin"]) or _extent(
        v, starts, [i for i in range(n) if group[i] in ("face", "eyes", "mouth")])
    face_h = float(face[1][1] - face[0][1]) if face else 0.0
    moved = False
    if param in ("ParamEyeBallX", "ParamEyeBallY"):
        for side in ("l", "r"):
            whites = _extent(v, starts, [i for i in range(n) if cls[i] == f"eyes/white_{side}"])
            irises = [i for i in range(n) if cls[i] == f"eyes/iris_{side}" and movable[i]]
            iris = _extent(v, starts, irises)
            if whites is None or iris is None:
                continue
            size = whites[1] - whites[0]
            step = np.array([GAZE_X * size[0], 0.0]) if param == "ParamEyeBallX" else np.array([0.0, -GAZE_Y * size[1]])
            for i in irises:
                out[starts[i]:starts[i + 1]] = step
                moved = True
    elif param in ("ParamBrowLY", "ParamBrowRY"):
        side = "l" if param == "ParamBrowLY" else "r"
        for i in range(n):
            if cls[i] == f"eyes/brow_{side}" and movable[i] and face_h > 0:
                out[starts[i]:starts[i + 1], 1] = -BROW_Y * face_h
                moved = True
    elif param in ("ParamBreath", "ParamBodyAngleY"):
        rise = (BREATH if param == "ParamBreath" else BODY_Y) * face_h
        torso = _extent(v, starts, [i for i in range(n) if group[i] in _TORSO])
        for i in range(n):
            if not movable[i] or rise <= 0:
                continue
            seg = slice(starts[i], starts[i + 1])
            if group[i] in _HEAD:
                out[seg, 1] = -rise
            elif group[i] in _TORSO and torso is not None and torso[1][1] > torso[0][1]:
                top, bottom = float(torso[0][1]), float(torso[1][1])
                out[seg, 1] = -rise * np.clip((bottom - v[seg, 1]) / (bottom - top), 0.0, 1.0)
            else:
                continue
            moved = True
    else:
        raise ValueError(f"{param}: not one of {', '.join(STRUCTURAL_PARAMS)}")
    return out if moved else None


def offsets_at(param: str, qbar: float, pose_at_max: np.ndarray) -> np.ndarray:
    """The keypose at ``qbar`` (the value mapped to [-1, 1] over the parameter's range,
    ``Parameter.unit``) from its maximum's offsets: linear from rest to the maximum
    above the standard default, and to the mirror image below it."""
    p = STANDARD[param]
    rest = 2.0 * (p.default - p.min) / (p.max - p.min) - 1.0
    if qbar >= rest:
        frac = (qbar - rest) / (1.0 - rest) if rest < 1.0 else 0.0
    else:
        frac = -(rest - qbar) / (rest + 1.0)
    return frac * pose_at_max


def with_structural_keyposes(rig: Rig, static: set[str] | None = None) -> Rig:
    """``rig`` with tracks for each of ``STRUCTURAL_PARAMS`` that it has no tracks for and
    whose layers it has (the parameter added at its standard range where missing; keys at
    the range's minimum, rest and maximum). Layers in ``static`` do not move."""
    static = static or set()
    tracked = {t.parameter for t in rig.tracks}
    have = {p.id: p for p in rig.parameters}
    starts = rig.vertex_starts()
    vertices = np.concatenate([l.mesh.vertices for l in rig.layers]) if rig.layers else np.zeros((0, 2))
    cls = [l.cls for l in rig.layers]
    movable = np.array([l.id not in static for l in rig.layers], bool)
    tracks, added = [], []
    for pid in STRUCTURAL_PARAMS:
        if pid in tracked:
            continue
        at_max = max_pose(pid, vertices, starts, cls, movable)
        if at_max is None:
            continue
        p = have.get(pid) or Parameter(pid, float(STANDARD[pid].min), float(STANDARD[pid].default),
                                       float(STANDARD[pid].max))
        keys = sorted({float(p.min), float(p.default), float(p.max)})
        poses = [offsets_at(pid, p.unit(k), at_max) for k in keys]
        for i, layer in enumerate(rig.layers):
            seg = slice(starts[i], starts[i + 1])
            off = np.stack([q[seg] for q in poses]).astype(np.float32)
            if np.abs(off).max(initial=0.0) > 0:
                tracks.append(Track(layer.id, pid, np.array(keys, np.float32), off))
        if pid not in have:
            added.append(p)
    if not tracks:
        return rig
    return dataclasses.replace(rig, parameters=list(rig.parameters) + added, tracks=list(rig.tracks) + tracks)
