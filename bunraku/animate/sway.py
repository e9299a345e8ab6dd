"""Hair sway for made rigs: ParamHairFront / ParamHairSide / ParamHairBack tracks built
from each hair layer's own rest mesh, for the runtime's physics to drive.

Stage 2 predicts the paper's 8 parameters and no hair sway; a VTuber's runtime swings
hair by driving these three standard parameters from the head and body angles
(``physics3.json``, written by the Cubism exporter when they have tracks). Each hair
layer bends sideways about its root, the top of the layer in the shared frame (y down):
at key +1 a vertex moves right by ``SWAY`` × the layer's height × t², t its height
below the root as a fraction of the layer's (0 at the root, 1 at the tip), so the root
stays put and the tip swings furthest; key -1 is the mirror image. Bangs and every
other front lock follow ParamHairFront, side locks ParamHairSide, back hair and tails
ParamHairBack.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from bunraku.rig.model import Parameter, Rig, Track
from bunraku.rig.parameters import STANDARD

__all__ = ["PENDULUM_DAMPING", "PENDULUM_HZ", "SWAY", "SWAY_PARAMS", "pendulum_sway", "with_hair_sway"]

#: Hair subclass -> the standard sway parameter that moves it.
SWAY_PARAMS = {"hair/front": "ParamHairFront", "hair/side_l": "ParamHairSide", "hair/side_r": "ParamHairSide",
               "hair/back": "ParamHairBack", "hair/tail": "ParamHairBack"}
#: Sideways reach of a layer's tip at key ±1, as a fraction of the layer's height.
SWAY = 0.12


def with_hair_sway(rig: Rig, static: set[str] | None = None) -> Rig:
    """``rig`` with a sway track for every hair layer (not in ``static``), keyed at the
    minimum, rest and maximum of its ``SWAY_PARAMS`` parameter: the rig's own range where
    it has the parameter, else the standard -1, 0, 1 (the parameter is added). The
    maximum bends the layer right, the minimum left. A parameter the rig already has
    tracks for (an imported rig's own sway) is left as it is."""
    static = static or set()
    have = {p.id: p for p in rig.parameters}
    tracked = {t.parameter for t in rig.tracks}
    tracks, added = [], {}
    for layer in rig.layers:
        pid = SWAY_PARAMS.get(layer.cls)
        if pid is None or pid in tracked or layer.id in static or layer.mesh.vertex_count == 0:
            continue
        p = have.get(pid) or added.get(pid) or Parameter(
            pid, float(STANDARD[pid].min), float(STANDARD[pid].default), float(STANDARD[pid].max))
        if not p.min < p.default < p.max:
            continue  # a range with no room either side of rest: no sway to give
        keys = np.array([p.min, p.default, p.max], np.float32)
        v = layer.mesh.vertices.astype(np.float64)
        top, bottom = float(v[:, 1].min()), float(v[:, 1].max())
        height = bottom - top
        if height <= 0:
            continue
        t = np.clip((v[:, 1] - top) / height, 0.0, 1.0)
        off = np.zeros((3, len(v), 2), np.float32)
        off[2, :, 0] = SWAY * height * t * t
        off[0, :, 0] = -off[2, :, 0]
        tracks.append(Track(layer.id, pid, keys, off))
        if pid not in have:
            added[pid] = p
    if not tracks:
        return rig
    return dataclasses.replace(rig, parameters=list(rig.parameters) + list(added.values()),
                               tracks=list(rig.tracks) + tracks)


#: The pendulum a sway parameter follows when nothing but the rig drives it (the preview
#: loop; the viewer's hair physics runs the same one): frequency (Hz) per parameter and
#: damping ratio. A runtime uses the export's physics3.json instead.
PENDULUM_HZ = {"ParamHairFront": 1.6, "ParamHairSide": 1.3, "ParamHairBack": 1.0}
PENDULUM_DAMPING = 0.25


def pendulum_sway(head: np.ndarray, fps: float, params: tuple[str, ...] = tuple(PENDULUM_HZ),
                  substeps: int = 10) -> dict[str, np.ndarray]:
    """Sway values in [-1, 1] per frame for a head input ``head`` (frames,) in [-1, 1]
    (ParamAngleX over its half range): each parameter a damped pendulum that the head's
    change of speed kicks the other way, so a sudden turn swings the hair and it settles.
    ``fps``: frames per second of ``head``. {parameter id: (frames,) float64}."""
    head = np.asarray(head, np.float64)
    dt = 1.0 / fps
    rate = np.diff(head, prepend=head[:1]) / dt
    kick = np.diff(rate, prepend=0.0)
    out = {}
    for pid in params:
        w = 2.0 * np.pi * PENDULUM_HZ[pid]
        x = v = 0.0
        vals = np.empty(len(head))
        for f in range(len(head)):
            v -= kick[f]
            for _ in range(substeps):
                v += (-w * w * x - 2.0 * PENDULUM_DAMPING * w * v) * (dt / substeps)
                x += v * (dt / substeps)
            vals[f] = min(max(x, -1.0), 1.0)
        out[pid] = vals
    return out
