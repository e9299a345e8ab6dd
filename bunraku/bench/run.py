"""Live2D-Bench on one character, and over many: the scoring half of ``bunraku bench``.

Everything here takes what the pipeline made (the artist's rig, its ground-truth stack,
the predicted stacks, the rigs made from them, Stage 2 predictors) and returns plain,
JSON-ready dicts, or pictures as arrays; the pipeline half (importing a model, Stage 1,
``bunraku rig``'s Stage 2, the per-model cache, the workers) is ``bunraku.livebench``,
which sits above ``corpus``, ``train`` and ``pipeline``. The metrics are the package's
own, never re-implemented:

- Stage 1: ``bunraku.bench.stage1`` (penalised alpha IoU, order, Cov-MAE, ...), the
  static layers (the background the gate separates) dropped before scoring as
  ``benchmarks/bench_stage1.py`` drops them; per ground-truth layer-count bin
  (``LAYER_BINS``: the paper's 10-20 / 20-35 / 35+, and below 10, which the paper has not);
- Stage 2 on the artist's layers and meshes: ``bunraku.bench.stage2`` (direction cosine,
  area-weighted cosine, magnitude ratio) and ``bunraku.bench.pixels`` (the artist's pixel
  change reproduced per key, key PSNR, the contact sheet);
- loops: every made rig and the artist's rig play the same loops (rest -> max -> rest ->
  min -> rest of each loop parameter, ``frames`` frames each) at ``SIZE`` px over white,
  scored frame by frame (``loop_frames``, ``frame_scores``; the end-to-end benchmark
  ``benchmarks/bench_stage1_loop.py`` uses the same two functions);
- holes: ``bunraku.bench.holes.rig_holes``;
- blink closure and mouth opening: ``bunraku.bench.closure``;
- Stage 2 on the made rigs, against the artist's field carried to their vertices:
  ``bunraku.bench.carried``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bunraku.bench.stage1 import Stage1Scores, aggregate_stage1, composite, score_stage1
from bunraku.decompose.stack import LayerStack

#: Render size (longer side, px) and background of the illustration, the loops and the
#: Stage 1 canvases.
SIZE = 512
WHITE = (255, 255, 255)
#: Frames per parameter loop.
LOOP_FRAMES = 12
#: Ground-truth layer-count bins (lower bound inclusive): the paper's three, and one
#: below them.
LAYER_BINS = (("under 10", 0), ("10-20", 10), ("20-35", 20), ("35+", 35))
#: Stage 1 fields kept per character (everything ``score_stage1`` returns but the matches).
STAGE1_FIELDS = tuple(f.name for f in dataclasses.fields(Stage1Scores) if f.name != "matches")
#: Stage 2 triple and pixel-key fields, in the order they are stored.
TRIPLE_FIELDS = ("layer", "param", "qbar", "cos", "cos_area", "mag", "moving")
KEY_FIELDS = ("param", "qbar", "score", "changed", "sq_err", "pixels")
#: Loop scores summarised per method (``frame_scores`` without the animated SSIM).
LOOP_FIELDS = ("rest_psnr", "rest_ssim", "anim_psnr")


def layer_bin(m: int) -> str:
    """The ``LAYER_BINS`` name of a ground truth with ``m`` layers."""
    name = LAYER_BINS[0][0]
    for n, lo in LAYER_BINS:
        if m >= lo:
            name = n
    return name


# --- loops ---------------------------------------------------------------------------


def loop_frames(rig, params: list[str], frames: int, size: int = SIZE) -> list[np.ndarray]:
    """RGB frames (over white) of each parameter's loop, one after another."""
    from bunraku.render import loop_values, render_frames

    values = [v for p in params for v in loop_values(rig, p, frames)]
    return [f[..., :3] for f in render_frames(rig, values, size, background=WHITE)]


def frame_scores(pred: list[np.ndarray], true: list[np.ndarray], frames: int, anim_ssim: bool = True) -> dict:
    """PSNR / SSIM at rest (frame 0 of the first loop) and over the animated frames (those
    whose loop phase is away from rest): PSNR of their pooled squared error, mean SSIM
    (left out with ``anim_ssim`` off: about 85 ms a 512 px frame, most of a loop's cost)."""
    from bunraku.render.compare import psnr, ssim

    moving = [i for i in range(len(true)) if abs(np.sin(2.0 * np.pi * (i % frames) / frames)) > 0.01]
    # the pooled PSNR of the moving frames, a frame at a time (not a float copy of the loop)
    sq = sum(float(np.square(pred[i].astype(np.int32) - true[i].astype(np.int32), dtype=np.int64).sum())
             for i in moving)
    n = sum(true[i].size for i in moving)
    anim = float("inf") if sq == 0 else 10.0 * float(np.log10(255.0**2 * n / sq))
    out = {"rest_psnr": psnr(pred[0], true[0], 255.0), "rest_ssim": ssim(pred[0], true[0]), "anim_psnr": anim}
    if anim_ssim:
        out["anim_ssim"] = float(np.mean([ssim(pred[i], true[i]) for i in moving]))
    return out


def loop_params(artist, rigs, candidates) -> list[str]:
    """The ``candidates`` (parameter ids, in order) that the artist's rig and every rig of
    ``rigs`` have."""
    ids = {p.id for p in artist.parameters}
    return [p for p in candidates if p in ids and all(p in {q.id for q in r.parameters} for r in rigs)]


def score_loops(artist, made: dict, image: np.ndarray, params: list[str], frames: int = LOOP_FRAMES,
                size: int = SIZE, anim_ssim: bool = False) -> tuple[dict, list[np.ndarray], dict[str, list[np.ndarray]]]:
    """{method: loop scores (``frame_scores``)} for the still illustration (``"still
    image"``) and every rig of ``made`` {method: Rig}, against the artist's loops; and the
    frames (the artist's, then {method: frames}) for the loop pair. Empty when ``params``
    is."""
    if not params:
        return {}, [], {}
    truth = loop_frames(artist, params, frames, size)
    out = {"still image": frame_scores([image[..., :3]] * len(truth), truth, frames, anim_ssim)}
    shown = {}
    for name, rig in made.items():
        shown[name] = loop_frames(rig, params, frames, size)
        out[name] = frame_scores(shown[name], truth, frames, anim_ssim)
    return out, truth, shown


def loop_pair(truth: list[np.ndarray], ours: list[np.ndarray], scale: float = 0.5) -> list[np.ndarray]:
    """(H, W, 4) uint8 frames: the artist's loop and ours side by side (scaled by
    ``scale``, a 4 px white gap), for ``bunraku.render.video.write_animation``."""
    from PIL import Image

    out = []
    for a, b in zip(truth, ours):
        h, w = a.shape[:2]
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        ta = np.asarray(Image.fromarray(a[..., :3]).resize(size, Image.Resampling.BOX))
        tb = np.asarray(Image.fromarray(b[..., :3]).resize(size, Image.Resampling.BOX))
        gap = np.full((size[1], 4, 3), 255, np.uint8)
        rgb = np.concatenate([ta, gap, tb], 1)
        out.append(np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]))
    return out


# --- Stage 1 -------------------------------------------------------------------------


def character_layers(stack: LayerStack) -> LayerStack:
    """The stack without its static layers (the background the gate separates): what the
    ground truth, which has none, is compared with."""
    return dataclasses.replace(stack, layers=[l for l in stack.layers if not l.static])


def score_stacks(stacks: dict[str, LayerStack], gt: LayerStack) -> dict[str, dict]:
    """{method: Stage 1 scores (``STAGE1_FIELDS``)} of each predicted stack against ``gt``;
    a stack with no character layer left scores ``None``."""
    out = {}
    for name, st in stacks.items():
        pred = character_layers(st)
        scores = score_stage1(pred, gt) if pred.layers else None
        out[name] = None if scores is None else {f: getattr(scores, f) for f in STAGE1_FIELDS}
    return out


def _tile(rgba: np.ndarray, height: int) -> np.ndarray:
    """(height, w, 3) uint8: ``rgba`` (canvas-sized) over a light checkerboard, scaled."""
    from PIL import Image

    h, w = rgba.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    board = np.where(((yy // 16) + (xx // 16)) % 2 == 0, 236, 252).astype(np.float64)[..., None]
    a = rgba[..., 3:4].astype(np.float64) / 255.0
    rgb = np.round(rgba[..., :3] * a + board * (1.0 - a)).astype(np.uint8)
    width = max(1, round(w * height / h))
    return np.asarray(Image.fromarray(rgb).resize((width, height), Image.Resampling.LANCZOS))


def stack_strip(rows: list[tuple[str, LayerStack]], height: int = 112, most: int = 14) -> np.ndarray:
    """(H, W, 3) uint8 picture: per row (its label, a stack) the composite over white and
    then the stack's layers back to front over a checkerboard, each ``height`` px tall;
    with more than ``most`` layers, the ``most`` largest (by alpha) in stack order."""
    from PIL import Image, ImageDraw

    from bunraku.decompose.crop import place_on_canvas

    pad, label_h = 4, 14
    lines = []
    for label, st in rows:
        comp = composite(st)
        tiles = [_tile(np.dstack([comp, np.full(comp.shape[:2], 255, np.uint8)]), height)]
        keep = list(range(len(st.layers)))
        if len(keep) > most:
            area = [float(l.texture[..., 3].sum()) for l in st.layers]
            keep = sorted(sorted(keep, key=lambda i: (-area[i], i))[:most])
        for i in keep:
            l = st.layers[i]
            tiles.append(_tile(place_on_canvas(l.texture, l.box, st.width, st.height), height))
        widths = [t.shape[1] for t in tiles]
        line = Image.new("RGB", (sum(widths) + pad * len(tiles), height + label_h), (255, 255, 255))
        ImageDraw.Draw(line).text((2, 1), f"{label}: {len(st.layers)} layers"
                                  + (f" ({len(keep)} largest shown)" if len(keep) < len(st.layers) else ""),
                                  fill=(0, 0, 0))
        x = 0
        for t in tiles:
            line.paste(Image.fromarray(t), (x, label_h))
            x += t.shape[1] + pad
        lines.append(np.asarray(line))
    w = max(l.shape[1] for l in lines)
    lines = [np.pad(l, ((0, pad), (0, w - l.shape[1]), (0, 0)), constant_values=255) for l in lines]
    return np.concatenate(lines, 0)


# --- Stage 2 -------------------------------------------------------------------------


def score_stage2(character, predictors: dict) -> dict[str, list[list]]:
    """{method: triples as rows of ``TRIPLE_FIELDS``} of each predictor (an object with
    ``predict(character, record)``; with a ``vocab``, only the parameters it names) on
    one character (``bunraku.animate.data.Character`` with records)."""
    from bunraku.bench.stage2 import evaluate

    return {name: [[t.layer, t.param, t.qbar, t.cos, t.cos_area, t.mag, t.moving]
                   for t in evaluate(p, [character])] for name, p in predictors.items()}


def score_made(made: dict, artist, name: str, params: list[str] | None = None) -> dict[str, list[list]]:
    """{method: triples as rows of ``TRIPLE_FIELDS``} of each made rig's own keyposes
    against the artist's field carried over to its vertices (``bunraku.bench.carried``);
    a rig whose canvas has another aspect gets no rows."""
    from bunraku.bench.carried import OwnKeys, carried_character

    out = {}
    for method, rig in made.items():
        try:
            c = carried_character(artist, rig, name, params)
        except ValueError:
            out[method] = []
            continue
        out.update(score_stage2(c, {method: OwnKeys(rig)}))
    return out


def score_pixels(character, rig, predictors: dict, sheet_method: str) -> tuple[dict[str, list[list]], np.ndarray | None]:
    """{method: scored keys as rows of ``KEY_FIELDS``} (``bunraku.bench.pixels``) of each
    predictor on the character's rig, and the contact sheet of ``sheet_method``'s keys
    (None when no key is scored)."""
    from bunraku.bench.pixels import evaluate_pixels

    sheets: list[np.ndarray] = []
    keys = evaluate_pixels(predictors, [character], {character.name: rig},
                           on_sheet=lambda _name, image: sheets.append(image), sheet_method=sheet_method)
    rows = {name: [[k.param, k.qbar, k.score, k.changed, k.sq_err, k.pixels] for k in ks]
            for name, ks in keys.items()}
    return rows, (sheets[0] if sheets else None)


def score_holes(made: dict, artist) -> dict:
    """{method: ``bunraku.bench.holes.rig_holes`` of the made rig against the artist's}
    on the paper's 8 parameters; a rig whose frames differ in shape from the artist's
    gets ``{"error": ...}``."""
    from bunraku.bench.holes import rig_holes

    out = {}
    for name, rig in made.items():
        try:
            out[name] = rig_holes(rig, artist)
        except ValueError as e:
            out[name] = {"error": str(e)}
    return out


def score_closure(made: dict, artist) -> dict:
    """{"artist": its own ``bunraku.bench.closure.shut_iris``, method: {"iris_shut": the
    made rig's, "mouth_ratio": ``mouth_opening_ratio`` against the artist's (None when
    the frames differ in shape)}}."""
    from bunraku.bench.closure import mouth_opening_ratio, shut_iris

    out: dict = {"artist": {"iris_shut": shut_iris(artist), "mouth_ratio": 1.0}}
    for name, rig in made.items():
        try:
            ratio = mouth_opening_ratio(rig, artist)
        except ValueError:
            ratio = None
        out[name] = {"iris_shut": shut_iris(rig), "mouth_ratio": ratio}
    return out


def _mean_of(values) -> float | None:
    xs = [v for v in values if _finite(v)]
    return float(np.mean(xs)) if xs else None


# --- over many characters ------------------------------------------------------------


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _stage1_scores(row: dict) -> Stage1Scores:
    return Stage1Scores(**row, matches=[])


def per_character(result: dict) -> dict:
    """The headline numbers of one character's result (``bunraku.livebench``'s per-model
    dict): one flat {column: value} row, for the tables, the CSV and the failure gallery."""
    from bunraku.bench.pixels import PixelKey, summarise_pixels
    from bunraku.bench.stage2 import Triple, summarise

    name = result["name"]
    row: dict = {"name": name, "path": result["path"], "format": result["format"], "gt_layers": result["stage1"]["m"],
                 "bin": layer_bin(result["stage1"]["m"])}
    for method, s in result["stage1"]["methods"].items():
        for f in ("n", "iou_pen", "order_match", "cov_mae"):
            row[f"stage1 {method}: {f}"] = None if s is None else s[f]
    for method, rows in result["stage2"]["triples"].items():
        triples = [Triple(name, *r) for r in rows]
        s = summarise(triples)["per_character"].get(name) if triples else None
        for f in ("cos", "cos_area", "mag"):
            row[f"stage2 {method}: {f}"] = None if s is None else s[f]
    for method, rows in result.get("made", {}).items():
        triples = [Triple(name, *r) for r in rows]
        s = summarise(triples)["per_character"].get(name) if triples else None
        for f in ("cos", "mag"):
            row[f"made {method}: {f}"] = None if s is None else s[f]
    for method, rows in result["pixels"]["keys"].items():
        keys = [PixelKey(name, *r) for r in rows]
        s = summarise_pixels(keys)["per_character"].get(name) if keys else None
        row[f"pixels {method}: score"] = None if s is None else s["score"]
        row[f"pixels {method}: key_psnr"] = None if s is None else s["key_psnr"]
    for method, s in result["loops"]["methods"].items():
        row[f"loops {method}: anim_psnr"] = s["anim_psnr"]
        row[f"loops {method}: rest_psnr"] = s["rest_psnr"]
    for method, h in result["holes"].items():
        row[f"holes {method}: hole"] = h.get("hole")
        row[f"holes {method}: tear"] = h.get("tear")
    for method, c in result.get("closure", {}).items():
        row[f"closure {method}: iris_shut"] = _mean_of(c["iris_shut"].values())
        if method != "artist":
            row[f"closure {method}: mouth_ratio"] = c["mouth_ratio"]
    return row


def summarise_results(results: list[dict]) -> dict:
    """The benchmark's summary over every scored character's result: Stage 1 aggregated
    (``aggregate_stage1``) per method, over all characters and per ``LAYER_BINS`` bin;
    Stage 2 (``bunraku.bench.stage2.summarise``) and pixels
    (``bunraku.bench.pixels.summarise_pixels``) per method over the triples and keys of
    every character; the loops' and holes' medians and means per method."""
    from bunraku.bench.pixels import PixelKey, summarise_pixels
    from bunraku.bench.stage2 import Triple, summarise

    out: dict = {"characters": len(results)}
    s1: dict = {"all": {}, "bins": {}}
    methods = list(dict.fromkeys(m for r in results for m in r["stage1"]["methods"]))
    for m in methods:
        cases = [(r, r["stage1"]["methods"].get(m)) for r in results]
        cases = [(r, s) for r, s in cases if s is not None]
        if cases:
            s1["all"][m] = aggregate_stage1([_stage1_scores(s) for _, s in cases])
        for b, _ in LAYER_BINS:
            sel = [_stage1_scores(s) for r, s in cases if layer_bin(r["stage1"]["m"]) == b]
            if sel:
                s1["bins"].setdefault(b, {})[m] = aggregate_stage1(sel)
    out["stage1"] = s1

    def by_method(rows_of) -> dict:
        """{method: Stage 2 summary over every character's triples}, ``rows_of(result)``
        giving a character's {method: triple rows}."""
        summaries = {}
        for m in dict.fromkeys(m for r in results for m in rows_of(r)):
            triples = [Triple(r["name"], *t) for r in results for t in rows_of(r).get(m, [])]
            if triples:
                summaries[m] = summarise(triples)
                del summaries[m]["per_character"]
        return summaries

    out["stage2"] = by_method(lambda r: r["stage2"]["triples"])
    out["made"] = by_method(lambda r: r.get("made", {}))

    px = {}
    for m in dict.fromkeys(m for r in results for m in r["pixels"]["keys"]):
        keys = [PixelKey(r["name"], *k) for r in results for k in r["pixels"]["keys"].get(m, [])]
        if keys:
            px[m] = summarise_pixels(keys)
            del px[m]["per_character"]
    out["pixels"] = px

    loops = {}
    for m in dict.fromkeys(m for r in results for m in r["loops"]["methods"]):
        vals = [r["loops"]["methods"][m] for r in results if m in r["loops"]["methods"]]
        loops[m] = {"characters": len(vals)}
        for f in LOOP_FIELDS:
            xs = [v[f] for v in vals if _finite(v.get(f))]
            loops[m][f + "_median"] = float(np.median(xs)) if xs else None
    out["loops"] = loops

    holes = {}
    for m in dict.fromkeys(m for r in results for m in r["holes"]):
        vals = [r["holes"][m] for r in results if m in r["holes"] and "error" not in r["holes"][m]]
        if vals:
            holes[m] = {"characters": len(vals),
                        "hole_mean": float(np.mean([v["hole"] for v in vals])),
                        "tear_mean": float(np.mean([v["tear"] for v in vals]))}
    out["holes"] = holes

    closure = {}
    for m in dict.fromkeys(m for r in results for m in r.get("closure", {})):
        eyes = [v for r in results for v in r.get("closure", {}).get(m, {}).get("iris_shut", {}).values()
                if _finite(v)]
        mouths = [r["closure"][m]["mouth_ratio"] for r in results
                  if m in r.get("closure", {}) and _finite(r["closure"][m]["mouth_ratio"])]
        closure[m] = {"eyes": len(eyes), "iris_shut_median": float(np.median(eyes)) if eyes else None,
                      "mouths": len(mouths), "mouth_ratio_median": float(np.median(mouths)) if mouths else None}
    out["closure"] = closure
    return out


#: (column of ``per_character``'s row, title, True when higher is better) of the failure
#: gallery, given the Stage 1 method, the Stage 2 model's name and the main made rig's.
def gallery_metrics(stage1: str, model: str, made: str) -> list[tuple[str, str, bool]]:
    return [
        (f"stage1 {stage1}: iou_pen", f"Stage 1 ({stage1}): penalised alpha IoU", True),
        (f"stage1 {stage1}: order_match", f"Stage 1 ({stage1}): order accuracy", True),
        (f"stage2 {model}: cos", "Stage 2 on artist layers: direction cosine", True),
        (f"pixels {model}: score", "artist's pixel change reproduced", True),
        (f"loops {made}: anim_psnr", f"animated PSNR, {made}", True),
        (f"holes {made}: hole", f"hole fraction, {made}", False),
        (f"closure {made}: iris_shut", f"iris left visible when shut, {made}", False),
        (f"made {made}: cos", f"Stage 2 on the made rig ({made}): direction cosine", True),
    ]

