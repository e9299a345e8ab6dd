"""The runtime: parameter values -> deformed vertices, opacity and draw order.

Per parameter, each track is linearly interpolated between the two keys bracketing the
value (clamped at the first and last key, paper Eq. 7); the offsets of several parameters
add (the Cubism superposition). Opacity and draw order combine the same way, as changes
from the layer's rest value. Everything that draws or measures a rig goes through this.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from bunraku.errors import UserError
from bunraku.rig.model import Rig


class UnknownParameterError(UserError, KeyError):
    def __init__(self, pid: str, known: list[str]):
        super().__init__(pid)
        self.pid = pid
        self.known = known

    def __str__(self) -> str:
        return f"unknown parameter {self.pid!r} (the rig has: {', '.join(self.known) or 'none'})"


class NonFiniteValueError(UserError, ValueError):
    """A parameter value that is NaN or infinite: an input error, never clamped."""

    def __init__(self, pid: str, value: float):
        super().__init__(f"parameter {pid!r}: value {value!r} is not a finite number")


@dataclass
class Pose:
    """vertices: per layer in rig order, (N_i, 2) float64 shared-frame units.
    opacity: (L,) float64 in [0, 1]. order: (L,) layer indices, back to front."""

    vertices: list[np.ndarray]
    opacity: np.ndarray
    order: np.ndarray


def _interp_weights(keys: np.ndarray, value: float) -> tuple[int, float]:
    """Bracketing segment index i and blend t so that f = (1-t) f[i] + t f[i+1]."""
    if keys.size == 1:
        return 0, 0.0
    v = min(max(value, float(keys[0])), float(keys[-1]))
    i = int(np.searchsorted(keys, v, side="right")) - 1
    i = min(max(i, 0), keys.size - 2)
    t = (v - float(keys[i])) / (float(keys[i + 1]) - float(keys[i]))
    return i, t


@dataclass
class _Group:
    """All tracks of one parameter that share a key list, flattened over layers."""

    parameter: str
    keys: np.ndarray  # (K,) float64
    vertex_index: np.ndarray  # (n,) indices into the concatenated vertex array
    offsets: np.ndarray  # (K, n, 2) float64
    opacity_layers: np.ndarray  # (m,) layer indices with an opacity track
    opacity: np.ndarray  # (K, m) opacity change from rest
    order_layers: np.ndarray
    order: np.ndarray  # (K, m') draw-order change from rest


class Poser:
    """A rig compiled for repeated posing. ``Poser(rig)(values)`` == ``pose(rig, values)``.

    The rig must not be mutated while a Poser built from it is in use.
    """

    def __init__(self, rig: Rig):
        self.rig = rig
        self.param_ids = [p.id for p in rig.parameters]
        self._params = {p.id: p for p in rig.parameters}
        self._starts = rig.vertex_starts()
        self._rest = (
            np.concatenate([l.mesh.vertices for l in rig.layers]).astype(np.float64)
            if rig.layers
            else np.zeros((0, 2))
        )
        self._rest_opacity = np.array([l.opacity for l in rig.layers], np.float64)
        index = {l.id: i for i, l in enumerate(rig.layers)}
        buckets: dict[tuple[str, bytes], list] = {}
        for t in rig.tracks:
            buckets.setdefault((t.parameter, t.keys.tobytes()), []).append(t)
        self._groups: list[_Group] = []
        for (pid, _), tracks in buckets.items():
            keys = tracks[0].keys.astype(np.float64)
            vidx, offs, ol, op, dl, dd = [], [], [], [], [], []
            for t in tracks:
                li = index[t.layer]
                vidx.append(np.arange(self._starts[li], self._starts[li + 1]))
                offs.append(t.offsets)
                if t.opacity is not None:
                    ol.append(li)
                    op.append(t.opacity.astype(np.float64) - self._rest_opacity[li])
                if t.draw_order is not None:
                    dl.append(li)
                    dd.append(t.draw_order.astype(np.float64) - li)
            k = keys.size
            self._groups.append(
                _Group(
                    pid,
                    keys,
                    np.concatenate(vidx),
                    # joined in float32, then widened once: one float64 copy, not two
                    np.concatenate(offs, axis=1).astype(np.float64) if offs else np.zeros((k, 0, 2)),
                    np.array(ol, np.int64),
                    np.stack(op, axis=1) if op else np.zeros((k, 0)),
                    np.array(dl, np.int64),
                    np.stack(dd, axis=1) if dd else np.zeros((k, 0)),
                )
            )

    def values(self, values: Mapping[str, float] | None = None) -> dict[str, float]:
        """Complete a partial {parameter id: value} with defaults, checking every id and
        value (UnknownParameterError, NonFiniteValueError)."""
        out = {p.id: float(p.default) for p in self.rig.parameters}
        for pid, v in (values or {}).items():
            if pid not in self._params:
                raise UnknownParameterError(pid, self.param_ids)
            out[pid] = float(v)
            if not math.isfinite(out[pid]):
                raise NonFiniteValueError(pid, out[pid])
        return out

    def __call__(self, values: Mapping[str, float] | None = None) -> Pose:
        vals = self.values(values)
        verts = self._rest.copy()
        n_layers = len(self.rig.layers)
        opacity = self._rest_opacity.copy()
        order_value = np.arange(n_layers, dtype=np.float64)
        for g in self._groups:
            i, t = _interp_weights(g.keys, vals[g.parameter])
            j = min(i + 1, g.keys.size - 1)
            if g.vertex_index.size:
                verts[g.vertex_index] += (1.0 - t) * g.offsets[i] + t * g.offsets[j]
            if g.opacity_layers.size:
                opacity[g.opacity_layers] += (1.0 - t) * g.opacity[i] + t * g.opacity[j]
            if g.order_layers.size:
                order_value[g.order_layers] += (1.0 - t) * g.order[i] + t * g.order[j]
        per_layer = [verts[self._starts[k] : self._starts[k + 1]] for k in range(n_layers)]
        return Pose(per_layer, np.clip(opacity, 0.0, 1.0), np.argsort(order_value, kind="stable"))


def pose(rig: Rig, values: Mapping[str, float] | None = None) -> Pose:
    """Pose ``rig`` at ``values`` ({parameter id: value}; missing ids take their default)."""
    return Poser(rig)(values)
