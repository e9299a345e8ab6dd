"""Measure how exactly the official Cubism Core reproduces ``bunraku.rig.pose`` from an
exported .moc3: vertex error (canvas px), render order and opacity, at rest, at every
key of every parameter (the others at default) and at random in-range combinations."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bunraku.cubism.core import CubismModel
from bunraku.render.compare import psnr
from bunraku.rig.model import Rig
from bunraku.rig.pose import Poser


@dataclass
class Check:
    """Worst case over a set of poses: vertex error in canvas px, |opacity difference|,
    how many poses drew the layers in a different order, and how many poses had a
    visible drawable that the Core hid (it hides an object whose parameter leaves its keys)."""

    poses: int = 0
    max_px: float = 0.0
    max_opacity: float = 0.0
    order_mismatches: int = 0
    hidden: int = 0
    worst_values: dict = field(default_factory=dict)

    def add(self, px: float, op: float, order_ok: bool, hidden: int, values: dict) -> None:
        self.poses += 1
        self.hidden += 1 if hidden else 0
        if px > self.max_px:
            self.max_px, self.worst_values = px, dict(values)
        self.max_opacity = max(self.max_opacity, op)
        self.order_mismatches += 0 if order_ok else 1


@dataclass
class Report:
    rest: Check
    keys: Check
    random: Check


def key_poses(rig: Rig) -> list[dict[str, float]]:
    """One pose per (parameter, key) over all tracks, the others at default."""
    keys: dict[str, set[float]] = {}
    for t in rig.tracks:
        keys.setdefault(t.parameter, set()).update(float(k) for k in t.keys)
    out = []
    for p in rig.parameters:
        for k in sorted(keys.get(p.id, ())):
            out.append({p.id: p.clamp(k)})
    return out


def random_poses(rig: Rig, n: int, seed: int = 0) -> list[dict[str, float]]:
    """``n`` combinations of all parameters, each uniform in its range."""
    rng = np.random.default_rng(seed)
    return [{p.id: float(rng.uniform(p.min, p.max)) for p in rig.parameters} for _ in range(n)]


def compare(rig: Rig, model: CubismModel, poser: Poser,
            values: dict[str, float]) -> tuple[float, float, bool, int]:
    """(max vertex error px, max |opacity diff|, same draw order, hidden drawables)."""
    model.reset_parameters()
    model.set_parameters(values)
    model.update()
    p = poser(values)
    d = model.drawables()
    err = 0.0
    for got, v in zip(d, p.vertices):
        err = max(err, float(np.abs(got.vertices - rig.canvas.to_pixels(v)).max()))
    op = max((abs(x.opacity - float(o)) for x, o in zip(d, p.opacity)), default=0.0)
    order = np.argsort([x.render_order for x in d], kind="stable")
    # The Core flags a drawable at opacity 0 invisible, which is right; any other is not.
    hidden = sum(1 for x, o in zip(d, p.opacity) if not x.visible and o > 0)
    return err, op, bool(np.array_equal(order, p.order)), hidden


def verify(rig: Rig, moc3: bytes, n_random: int = 200, seed: int = 0) -> Report:
    """Load ``moc3`` in the official Core and compare it with the rig's own runtime."""
    model = CubismModel.from_moc3_bytes(moc3)
    if model.drawable_count != len(rig.layers):
        raise ValueError(f"moc3 has {model.drawable_count} drawables for {len(rig.layers)} layers")
    poser = Poser(rig)
    rep = Report(Check(), Check(), Check())
    rep.rest.add(*compare(rig, model, poser, {}), {})
    for v in key_poses(rig):
        rep.keys.add(*compare(rig, model, poser, v), v)
    for v in random_poses(rig, n_random, seed):
        rep.random.add(*compare(rig, model, poser, v), v)
    return rep


def extreme_poses(rig: Rig) -> list[dict[str, float]]:
    """Each parameter alone at its minimum and at its maximum (where that is not its
    default), the others at default."""
    out = []
    for p in rig.parameters:
        for v in (p.min, p.max):
            if v != p.default:
                out.append({p.id: float(v)})
    return out


def render_psnrs(rig: Rig, model3, poses: list[dict[str, float]]) -> list[float]:
    """PSNR of the official Cubism renderer drawing the exported ``model3`` against
    ``bunraku.render.render`` of ``rig``, per pose, on premultiplied RGBA at canvas size.
    Raises OfficialRendererUnavailable where the official renderer cannot start."""
    from bunraku.cubism.official_render import render_official
    from bunraku.render import render

    theirs = render_official(model3, poses, (rig.canvas.width, rig.canvas.height))
    out = []
    for v, img in zip(poses, theirs):
        ours = render(rig, v).astype(np.float64)
        ours[..., :3] *= ours[..., 3:] / 255.0
        out.append(psnr(np.round(ours).astype(np.uint8), img, 255.0))
    return out
