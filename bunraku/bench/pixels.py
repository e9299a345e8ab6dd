"""Stage 2 judged by what a viewer sees: the fraction of the artist's pixel change that a
predicted displacement field reproduces, per (parameter, keypose).

For one record (a parameter at one key, measured from the neutral pose as
``bunraku.animate.data.rig_records`` measures it) three frames of the same rig are drawn at
``SIZE`` px (longer side) over ``BACKGROUND``, with the rig's own textures and meshes:

- *rest*: the neutral pose;
- *artist*: the neutral pose with the parameter at the key, as the artist's tracks pose
  it (vertices, opacity and draw order);
- *ours*: the neutral pose with the predicted offsets added to every vertex (opacity and
  order stay at rest: Stage 2 predicts vertices only).

The key's score is ``1 - Σ|ours - artist| / Σ|rest - artist|`` over the pixels the
artist's key changes (any RGB channel differs from rest by more than ``CHANGE_GATE``
8-bit levels) and every channel: 1 is the artist's frame, 0 no better than standing still,
below 0 worse than standing still. Motion the prediction adds where the artist changes
nothing is not counted (that is what ``key_psnr`` sees). Keys that change fewer than
``MIN_CHANGED`` pixels are not scored.

Above a key, scores are averaged as the cosine is (``bunraku.bench.stage2``): over a
character's keys, then over characters; per parameter over the characters that have it,
and per parameter group (``GROUPS``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bunraku.animate.data import neutral_values
from bunraku.rig.model import Rig
from bunraku.rig.parameters import canonical_id
from bunraku.rig.pose import Pose

__all__ = ["BACKGROUND", "CHANGE_GATE", "GROUPS", "MIN_CHANGED", "SIZE", "PixelKey", "KeyRenderer",
           "evaluate_pixels", "format_pixel_table", "group_of", "key_sheet", "summarise_pixels"]

#: Render size (longer side, px) and background (RGB) of every frame scored.
SIZE = 512
BACKGROUND = (255, 255, 255)
#: A pixel changes when one RGB channel moves by more than this many 8-bit levels.
CHANGE_GATE = 2
#: A key whose artist frame changes fewer pixels than this is not scored.
MIN_CHANGED = 16

#: Parameter groups the targets are stated for (canonical ids).
GROUPS = {
    "head": ("ParamAngleX", "ParamAngleY", "ParamAngleZ"),
    "body": ("ParamBodyAngleX", "ParamBodyAngleY", "ParamBodyAngleZ"),
    "blink": ("ParamEyeLOpen", "ParamEyeROpen"),
    "mouth": ("ParamMouthOpenY",),
}


def group_of(param: str) -> str:
    """The ``GROUPS`` key holding a canonical parameter id, else ``"other"``."""
    for g, ids in GROUPS.items():
        if param in ids:
            return g
    return "other"


@dataclass
class PixelKey:
    """One scored key. ``score`` as in the module docstring; ``changed``: pixels the
    artist's key changes; ``sq_err``: Σ (ours - artist)² over the whole frame and its RGB
    channels (for ``key_psnr``); ``pixels``: the frame's pixel count."""

    character: str
    param: str
    qbar: float
    score: float
    changed: int
    sq_err: float
    pixels: int


class KeyRenderer:
    """One rig prepared for scoring many predictions of its records: the rest frame and
    each artist key frame are drawn once, whatever number of predictors are scored."""

    def __init__(self, rig: Rig, size: int = SIZE, background: tuple[int, int, int] = BACKGROUND):
        from bunraku.render.gl import Renderer

        self.rig, self.background = rig, background
        self._r = Renderer(rig, size)
        self._starts = rig.vertex_starts()
        self._neutral = neutral_values(rig)
        self._rest_pose = self._r.poser(self._neutral)
        self._rest = self._frame(self._rest_pose)
        self._keys: dict[tuple[str, float], tuple | None] = {}
        self._ids = {canonical_id(p.id): p.id for p in rig.parameters}

    def _frame(self, pose: Pose) -> np.ndarray:
        return self._r.render_pose(pose, self.background)[..., :3].astype(np.int16)

    def key(self, record) -> tuple | None:
        """The record's artist frame (H, W, 3) int16, its changed-pixel mask and the
        artist's summed change there, drawn and measured once however many predictions
        are scored; None when it changes fewer than ``MIN_CHANGED`` pixels."""
        k = (record.param, float(record.q))
        if k not in self._keys:
            art = self._frame(self._r.poser({**self._neutral, self._ids[record.param]: record.q}))
            d_rest = np.abs(self._rest - art)
            changed = d_rest.max(axis=2) > CHANGE_GATE
            scored = int(changed.sum()) >= MIN_CHANGED
            self._keys[k] = (art, changed, max(float(d_rest[changed].sum()), 1.0)) if scored else None
        return self._keys[k]

    def ours(self, offsets: np.ndarray) -> np.ndarray:
        """(H, W, 3) int16 frame of the neutral pose displaced by ``offsets`` (V, 2),
        frame units, every layer's vertices concatenated in rig order."""
        off = np.asarray(offsets, np.float64)
        st = self._starts
        verts = [v + off[st[i]:st[i + 1]] for i, v in enumerate(self._rest_pose.vertices)]
        return self._frame(Pose(verts, self._rest_pose.opacity, self._rest_pose.order))

    def score(self, character: str, record, offsets: np.ndarray, frames: list | None = None) -> PixelKey | None:
        """The record's key scored for ``offsets``; None when the artist's key changes
        fewer than ``MIN_CHANGED`` pixels. With ``frames`` (a list), a scored key appends
        (label, rest, artist, ours, changed mask) to it for ``key_sheet``."""
        key = self.key(record)
        if key is None:
            return None
        art, changed, rest_change = key
        ours = self.ours(offsets)
        d_ours = np.abs(ours - art)
        score = 1.0 - float(d_ours[changed].sum()) / rest_change
        sq = float((d_ours.astype(np.float64) ** 2).sum())
        if frames is not None:
            frames.append((f"{record.param.removeprefix('Param')}={record.q:g}  {score:+.2f}",
                           self._rest, art, ours, changed))
        return PixelKey(character, record.param, float(record.qbar), score, int(changed.sum()), sq,
                        int(art.shape[0] * art.shape[1]))

    def release(self) -> None:
        self._r.release()


#: Tile size (px) of ``key_sheet``.
SHEET_TILE = 200


def _crop_box(changed: np.ndarray) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) frame pixels: the square around the changed pixels, grown by a
    quarter on every side and kept inside the frame."""
    ys, xs = np.nonzero(changed)
    h, w = changed.shape
    cx, cy = (xs.min() + xs.max() + 1) / 2.0, (ys.min() + ys.max() + 1) / 2.0
    half = min(max(xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()) * 0.75, max(w, h) / 2.0)
    half = max(half, 16.0)
    x0 = int(np.clip(round(cx - half), 0, max(w - 2 * half, 0)))
    y0 = int(np.clip(round(cy - half), 0, max(h - 2 * half, 0)))
    return x0, y0, min(w, int(x0 + 2 * half)), min(h, int(y0 + 2 * half))


def key_sheet(title: str, frames: list[tuple]) -> np.ndarray:
    """(H, W, 3) uint8 contact sheet of scored keys, one row each (its label and score):
    rest | artist | ours | the difference (|ours - artist| summed over RGB: white none,
    black ≥ 255 levels), every tile cropped to the square around what the artist's key
    changes and fitted into ``SHEET_TILE`` px. ``frames``: (label, rest, artist, ours,
    changed mask) per key, as ``KeyRenderer.score`` collects them."""
    from PIL import Image, ImageDraw

    t, pad, head, side = SHEET_TILE, 4, 20, 170
    sheet = Image.new("RGB", (side + 4 * (t + pad), head + len(frames) * (t + pad)), (235, 235, 235))
    draw = ImageDraw.Draw(sheet)
    draw.text((4, 4), title[:40], fill=(0, 0, 0))
    for c, name in enumerate(("rest", "artist", "ours", "difference")):
        draw.text((side + c * (t + pad) + 2, 4), name, fill=(0, 0, 0))
    for r, (label, rest, art, ours, changed) in enumerate(frames):
        y = head + r * (t + pad)
        draw.text((4, y + t // 2 - 6), label, fill=(0, 0, 0))
        x0, y0, x1, y1 = _crop_box(changed)
        diff = 255 - np.clip(np.abs(ours - art).sum(axis=2), 0, 255)
        for c, tile in enumerate((rest, art, ours, np.repeat(diff[..., None], 3, axis=2))):
            im = Image.fromarray(tile[y0:y1, x0:x1].astype(np.uint8))
            k = t / max(x1 - x0, y1 - y0)
            sheet.paste(im.resize((max(1, round(k * (x1 - x0))), max(1, round(k * (y1 - y0)))), Image.BOX),
                        (side + c * (t + pad), y))
    return np.asarray(sheet)


def evaluate_pixels(predictors: dict, characters, rigs: dict, params: list[str] | None = None,
                    size: int = SIZE, background: tuple[int, int, int] = BACKGROUND,
                    progress=None, on_sheet=None, sheet_method: str | None = None
                    ) -> dict[str, list[PixelKey]]:
    """{predictor name: its scored keys} over the records of ``characters`` that have a
    rig in ``rigs`` ({character name: the Rig its records were measured on, same layers
    and vertices}); ``predictors`` {name: object with ``predict(character, record)``},
    each scoring only the parameters in its ``vocab`` when it has one. With ``on_sheet``,
    ``on_sheet(character name, key_sheet of sheet_method's keys)`` is called per character."""
    out: dict[str, list[PixelKey]] = {n: [] for n in predictors}
    for c in characters:
        rig = rigs.get(c.name)
        if rig is None:
            continue
        if int(rig.vertex_starts()[-1]) != len(c.vertices):
            raise ValueError(f"{c.name}: the rig's vertices are not the character's")
        kr = KeyRenderer(rig, size, background)
        frames: list = []
        try:
            for r in c.records:
                if (params and r.param not in params) or kr.key(r) is None:
                    continue  # an unscored key is not predicted
                for name, p in predictors.items():
                    vocab = getattr(p, "vocab", None)
                    if vocab is not None and r.param not in vocab:
                        continue
                    k = kr.score(c.name, r, p.predict(c, r),
                                 frames if on_sheet is not None and name == sheet_method else None)
                    if k is not None:
                        out[name].append(k)
        finally:
            kr.release()
        if frames:
            on_sheet(c.name, key_sheet(f"{c.name} · {sheet_method}", frames))
        if progress is not None:
            progress()
    return out


def _psnr(sq: float, n: float) -> float:
    return float("inf") if sq <= 0 else float(10.0 * np.log10(255.0**2 * n / sq))


def summarise_pixels(keys: list[PixelKey]) -> dict:
    """Character-level summary: ``score_mean`` / ``score_median`` over characters (each
    the mean of its keys), per group and per parameter (means over the characters that
    have it), and ``key_psnr`` (dB, per character over its keys' pooled squared error of
    whole frames against the artist's, then the mean over characters)."""
    per_char: dict[str, list[PixelKey]] = {}
    for k in keys:
        per_char.setdefault(k.character, []).append(k)
    chars = sorted(per_char)

    def by(select) -> dict:
        out = {}
        for name, test in select:
            vals = [np.mean([k.score for k in per_char[c] if test(k)]) for c in chars
                    if any(test(k) for k in per_char[c])]
            if vals:
                out[name] = {"score": float(np.mean(vals)), "characters": len(vals)}
        return out

    c_score = np.array([np.mean([k.score for k in per_char[c]]) for c in chars])
    c_psnr = np.array([_psnr(sum(k.sq_err for k in per_char[c]), 3.0 * sum(k.pixels for k in per_char[c]))
                       for c in chars])
    params = sorted({k.param for k in keys})
    return {
        "characters": len(chars),
        "keys": len(keys),
        "score_mean": float(c_score.mean()) if chars else float("nan"),
        "score_median": float(np.median(c_score)) if chars else float("nan"),
        "key_psnr": float(c_psnr[np.isfinite(c_psnr)].mean()) if np.isfinite(c_psnr).any() else float("nan"),
        "per_group": by([(g, (lambda k, g=g: group_of(k.param) == g)) for g in (*GROUPS, "other")]),
        "per_param": by([(p, (lambda k, p=p: k.param == p)) for p in params]),
        "per_character": {c: {"score": float(s), "key_psnr": float(q), "keys": len(per_char[c])}
                          for c, s, q in zip(chars, c_score, c_psnr)},
    }


def format_pixel_table(rows: list[tuple[str, dict]]) -> str:
    """A Markdown table of pixel summaries (one row per method)."""
    groups = (*GROUPS, "other")
    head = ("| method | pixel change reproduced (mean) | median | "
            + " | ".join(groups) + " | key PSNR dB |\n|---|---|---|" + "---|" * len(groups) + "---|\n")
    body = ""
    for name, s in rows:
        cells = [f"{s['per_group'][g]['score']:.3f}" if g in s["per_group"] else "–" for g in groups]
        body += (f"| {name} | {s['score_mean']:.3f} | {s['score_median']:.3f} | " + " | ".join(cells)
                 + f" | {s['key_psnr']:.2f} |\n")
    return head + body
