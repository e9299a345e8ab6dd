"""``--preview``: the rig before and after the edit, at rest and at a few poses, in one
contact sheet (rows: before, after; columns: poses). Each pose column drives both rigs to
the same parameter values, so it shows the stored displacement frames on the new texture."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from bunraku.render import Renderer
from bunraku.rig import Rig

BACKGROUND = (255, 255, 255)


def _reach(rig: Rig, layer_ids: set[str] | None) -> dict[str, tuple[float, float]]:
    """param id -> (largest vertex displacement in frame units over the given layers'
    tracks, the key value where it happens)."""
    out: dict[str, tuple[float, float]] = {}
    for t in rig.tracks:
        if layer_ids is not None and t.layer not in layer_ids:
            continue
        mags = np.abs(t.offsets).reshape(t.keys.size, -1).max(axis=1) if t.offsets.size else np.zeros(t.keys.size)
        k = int(np.argmax(mags))
        if mags[k] > out.get(t.parameter, (0.0, 0.0))[0]:
            out[t.parameter] = (float(mags[k]), float(t.keys[k]))
    return out


def choose_poses(rig: Rig, layer_ids: set[str], count: int = 3) -> list[dict[str, float]]:
    """Up to ``count`` single-parameter poses, each parameter at the key where it moves
    vertices the most: first the parameters that move the edited layers, then others."""
    poses: list[dict[str, float]] = []
    for ids in (layer_ids, None):
        ranked = sorted(_reach(rig, ids).items(), key=lambda kv: (-kv[1][0], kv[0]))
        for pid, (_, key) in ranked:
            if len(poses) == count:
                return poses
            if all(pid not in p for p in poses):
                poses.append({pid: key})
    return poses


def _label(values: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in values.items()) or "rest"


def contact_sheet(before: Rig, after: Rig, poses: list[dict[str, float]], size: int = 256) -> np.ndarray:
    """(H, W, 3) uint8 sheet: row 1 ``before``, row 2 ``after``; column 1 the rest pose,
    then one column per pose; each tile ``size`` px on its longer side, on white."""
    columns = [{}] + list(poses)
    rows = []
    for rig in (before, after):
        r = Renderer(rig, size)
        try:
            rows.append([r.render(v, BACKGROUND)[..., :3] for v in columns])
        finally:
            r.release()
    th, tw = rows[0][0].shape[:2]
    pad, head, side = 4, 18, 56
    sheet = Image.new("RGB", (side + len(columns) * (tw + pad), head + 2 * (th + pad)), (235, 235, 235))
    draw = ImageDraw.Draw(sheet)
    for c, values in enumerate(columns):
        draw.text((side + c * (tw + pad) + 2, 3), _label(values)[: max(8, tw // 6)], fill=(0, 0, 0))
    for r, (name, tiles) in enumerate(zip(("before", "after"), rows)):
        y = head + r * (th + pad)
        draw.text((4, y + th // 2 - 6), name, fill=(0, 0, 0))
        for c, tile in enumerate(tiles):
            sheet.paste(Image.fromarray(tile), (side + c * (tw + pad), y))
    return np.asarray(sheet)
