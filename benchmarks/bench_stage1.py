"""Stage 1 on held-out characters, with the paper's Live2D-Bench metrics.

    .venv/bin/python benchmarks/bench_stage1.py [--samples DIR] [--cache DIR] [--poses 3]

Decomposers: (a) the trivial single-layer stack, (b) the learned segmentation without
completion, (c) with the classical completion (convex hull, pull-push), (d) with the
learned completion network (the default decomposer), (e) the same with its eyes rebuilt
from their pixels, as ``bunraku rig`` runs it (``bunraku.decompose.eyes``). Inputs: each held-out rig
(``corpus.HELD_OUT_GROUPS``, never trained on, and the third-party samples, never
trained on) rendered at 512 px over white at the rest pose and random poses; ground
truth: its drawables merged by part, one layer per draw-order run, at that pose
(``corpus.gt_stack``). Static layers (the white background the gate separates) are
dropped before scoring, as the ground truth has none. Also: the time to decompose a 1024 px illustration (median of 3, with
the single-layer decomposer's time in the same run as the baseline). Needs the Live2D
samples (``../shared/data``); writes ``out/bench_stage1.json`` and a contact sheet.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
from _util import median_time
from PIL import Image

from bunraku.bench.stage1 import aggregate_stage1, composite, score_stage1
from bunraku.decompose.learned import LearnedDecomposer
from bunraku.decompose.single import SingleLayerDecomposer
from bunraku.decompose.stack import LayerStack
from bunraku.render import render
from bunraku.train.stage1.corpus import HELD_OUT_GROUPS, gt_stack, import_samples, random_pose

REPO = Path(__file__).resolve().parents[1]

SIZE = 512
FIELDS = ("iou_full", "rgb_l1_full", "psnr", "ssim", "iou_pen", "rgb_l1_pen", "cost_pen",
          "order_match", "order_pen", "unmatched_rate", "cov_mae", "cov_over", "cov_under",
          "dice_loss_pen")


def character(stack: LayerStack) -> LayerStack:
    return dataclasses.replace(stack, layers=[l for l in stack.layers if not l.static])


def bin_of(m: int) -> str:
    return "10-20" if m < 20 else ("20-35" if m < 35 else "35+")


class _EyesRebuilt:
    """A decomposer's stack with its eyes rebuilt from their pixels, as
    ``decompose_image`` does after any decomposer (``bunraku.decompose.eyes``)."""

    def __init__(self, inner):
        self.inner, self.name = inner, inner.name

    def decompose(self, image):
        from bunraku.decompose.eyes import assemble_eyes

        return assemble_eyes(self.inner.decompose(image))[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=Path, default=REPO.parent / "shared/data/live2d-samples/cubism3")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bunraku-decomp"))
    ap.add_argument("--weights", type=Path, default=None, help="segmentation weights (default: shipped)")
    ap.add_argument("--completion", type=Path, default=None, help="completion weights (default: shipped)")
    ap.add_argument("--poses", type=int, default=3)
    ap.add_argument("--out", type=Path, default=REPO / "out")
    ap.add_argument("--limit", type=int, default=None, help="score only the first N held-out rigs")
    ap.add_argument("--gate", action="store_true",
                    help="only measure the character/background gate: the built-in example over "
                         "plain and gradient backgrounds and over sheets of paper, and the false "
                         "backdrops it finds in renders of the Live2D samples")
    ap.add_argument("--precompute", action="store_true",
                    help="only render and cache the inputs and ground-truth stacks")
    args = ap.parse_args()
    if args.gate:
        return _gate_bench(args)
    if not args.samples.is_dir():
        print(f"{args.samples} is absent: this benchmark needs the Live2D samples")
        return 0
    rigs = import_samples(args.samples, args.cache / "bundles")
    held = [r for r in rigs if r.group in HELD_OUT_GROUPS or not r.original][: args.limit]
    if args.precompute:
        for k, cr in enumerate(held):
            for p in range(args.poses):
                _case(cr, k, p, args.cache)
        return 0
    methods = {
        "single-layer": SingleLayerDecomposer(),
        "segmentation, no completion": LearnedDecomposer.load(args.weights, complete=False),
        "learned, classical completion": LearnedDecomposer.load(args.weights, completion_path=False),
        "learned (with completion)": LearnedDecomposer.load(args.weights, completion_path=args.completion),
    }
    methods["learned, eyes rebuilt (what bunraku rig runs)"] = _EyesRebuilt(methods["learned (with completion)"])
    scores: dict[str, list] = {m: [] for m in methods}
    cases = []
    sheet = []
    for k, cr in enumerate(held):
        for p in range(args.poses):
            gt, image = _case(cr, k, p, args.cache)
            row = [_exploded(gt)]
            case = {"rig": f"{cr.folder}/{cr.name}", "pose": p, "m": len(gt.layers),
                    "bin": bin_of(len(gt.layers)), "trained_on_licence": cr.original}
            for name, d in methods.items():
                pred = character(d.decompose(image))
                s = score_stage1(pred, gt)
                scores[name].append((case, s))
                case[name] = {f: getattr(s, f) for f in FIELDS} | {"n": s.n}
                if p == 1:
                    row.append(_exploded(pred))
            cases.append(case)
            if p == 1:
                sheet.append(row)
            print(f"{case['rig']} pose {p}: m={case['m']} " + "  ".join(
                f"{n}: iou_pen {case[n]['iou_pen']:.3f} order {_fmt(case[n]['order_match'])} "
                f"cov {case[n]['cov_mae']:.3f} n={case[n]['n']}" for n in methods), flush=True)

    summary = {}
    for group_name, keep in [("held-out originals", lambda c: c["trained_on_licence"]),
                             ("third-party (never trained)", lambda c: not c["trained_on_licence"]),
                             ("all", lambda c: True)]:
        summary[group_name] = {}
        for name in methods:
            sel = [s for c, s in scores[name] if keep(c)]
            if sel:
                summary[group_name][name] = aggregate_stage1(sel)
    by_bin = {}
    for b in ("10-20", "20-35", "35+"):
        for name in methods:
            sel = [s for c, s in scores[name] if c["bin"] == b]
            if sel:
                by_bin.setdefault(b, {})[name] = aggregate_stage1(sel)

    timing = _timing(held[0], methods)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_stage1.json").write_text(json.dumps(
        {"summary": summary, "by_bin": by_bin, "timing_s": timing, "cases": cases},
        indent=1, default=float))
    if sheet:
        _save_sheet(sheet, args.out / "bench_stage1_sheet.png")
    cols = ("iou_pen", "order_match", "order_pen", "cov_mae", "rgb_l1_pen", "cost_pen",
            "dice_loss_pen", "psnr", "ssim")
    for group_name, per in summary.items():
        if not per:
            continue
        print(f"\n## {group_name} ({next(iter(per.values()))['cases']} cases)")
        print("| method | " + " | ".join(cols) + " |")
        print("|---" * (len(cols) + 1) + "|")
        for name, agg in per.items():
            print(f"| {name} | " + " | ".join(
                _fmt(agg[c]) for c in cols) + " |")
    print("\n## by ground-truth layer bin (all cases): iou_pen / order_match / cov_mae")
    for b, per in by_bin.items():
        print(f"{b}: " + "; ".join(
            f"{n}: {a['iou_pen']:.3f} / {_fmt(a['order_match'])}"
            f" / {a['cov_mae']:.3f} ({a['cases']} cases)" for n, a in per.items()))
    print(f"\ntime to decompose a 1024 px illustration (median of 3, s): {timing}")
    return 0


def _case(cr, k: int, p: int, cache: Path) -> tuple[LayerStack, np.ndarray]:
    """(ground-truth stack, input image) of held-out rig ``k`` at pose ``p`` (0 = rest),
    cached under ``cache/bench-stage1``."""
    path = cache / "bench-stage1" / f"{cr.folder}__{cr.name}__{p}.pkl"
    if path.is_file():
        return pickle.loads(path.read_bytes())
    rng = np.random.default_rng([7, k])
    values = cr.rig.rest_values()
    for _ in range(p):
        values = random_pose(cr.rig, rng)
    gt = gt_stack(cr.rig, values, SIZE)
    image = render(cr.rig, values, size=SIZE, background=(255, 255, 255))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps((gt, image)))
    return gt, image


def _gate_bench(args) -> int:
    """Soft alpha IoU of the gate against the true alpha: the example's flattened image
    over three colours and two gradients (linear, vignette), and over sheets of paper or
    card on a table (the backdrop peel), lossless and JPEG q95 / q85; then how often the
    backdrop peel fires on renders of the Live2D samples over plain colours, where there
    is no backdrop to find."""
    import io

    from bunraku.decompose.gate import gate
    from bunraku.example.files import example_flat_png_path

    def encode(flat, q):
        if q is None:
            return flat
        buf = io.BytesIO()
        Image.fromarray(flat).save(buf, "JPEG", quality=q)
        return np.array(Image.open(buf))

    def run(flat):
        return gate(np.dstack([flat, np.full(flat.shape[:2], 255, np.uint8)]))

    im = np.array(Image.open(example_flat_png_path()).convert("RGBA")).astype(np.float64)
    a = im[..., 3] / 255.0
    h, w = a.shape
    u, v = np.meshgrid(np.linspace(0, 1, w), np.linspace(0, 1, h))
    r2 = ((u - 0.5) ** 2 + (v - 0.5) ** 2)[..., None] / 0.5
    backgrounds = {str(c): np.array(c, np.float64) for c in [(255, 255, 255), (40, 90, 160), (230, 200, 180)]}
    backgrounds["linear gradient"] = (1 - v[..., None]) * (120, 170, 230) + v[..., None] * (245, 215, 225)
    backgrounds["vignette"] = (1 - r2) * (250, 240, 200) + r2 * (150, 110, 70)
    paper, wood = (246, 242, 232), (120, 80, 50)
    sheets = {  # (sheet colour, table, corners in canvas pixels, rotation in degrees)
        "paper on wood, tilted 6°, the feet over its edge": (paper, wood, (70, 40, 410, 600), 6),
        "paper on wood, the feet over its edge": (paper, wood, (70, 40, 410, 600), 0),
        "blue card on white, tilted -4°": ((170, 200, 235), (255, 255, 255), (70, 40, 410, 600), -4),
        "paper on grey, the whole figure on it": (paper, (90, 90, 95), (60, 30, 420, 636), 0),
        "paper on the linear gradient": (paper, backgrounds["linear gradient"], (70, 40, 410, 600), 6),
        "paper behind the upper body only": (paper, wood, (90, 50, 390, 330), 3),
    }
    for name, (colour, table, box, angle) in sheets.items():
        cover = _quad_coverage((h, w), box, angle)[..., None]
        backgrounds[name] = np.asarray(table, np.float64) * (1 - cover) + np.asarray(colour, np.float64) * cover
    print("| background | encoding | gate soft alpha IoU | backdrop found |\n|---|---|---|---|")
    for name, bg in backgrounds.items():
        flat = np.round(im[..., :3] * a[..., None] + bg * (1 - a[..., None])).astype(np.uint8)
        for q in (None, 95, 85):
            g = run(encode(flat, q))
            iou = np.minimum(g.alpha, a).sum() / np.maximum(g.alpha, a).sum()
            found = any("backdrop" in n for n in g.notes)
            print(f"| {name} | {'PNG' if q is None else f'JPEG q{q}'} | {iou:.4f} | {'yes' if found else 'no'} |")
    if not args.samples.is_dir():
        print(f"{args.samples} is absent: no false-backdrop count on the Live2D samples")
        return 0
    fired, n = [], 0
    for k, cr in enumerate(import_samples(args.samples, args.cache / "bundles")):
        rng = np.random.default_rng([7, k])
        for values in (cr.rig.rest_values(), random_pose(cr.rig, rng)):
            for colour in [(255, 255, 255), (40, 90, 160), (230, 200, 180), (20, 20, 20)]:
                shot = render(cr.rig, values, size=SIZE, background=colour)[..., :3]
                for q in (None, 90):
                    n += 1
                    if any("backdrop" in t for t in run(encode(shot, q)).notes):
                        fired.append(f"{cr.folder}/{cr.name} over {colour}")
    print(f"\nfalse backdrops on renders of the Live2D samples (rest and a random pose, over white, "
          f"slate blue, beige and near-black, PNG and JPEG q90): {len(fired)} of {n}" + "".join(f"\n  {f}" for f in fired))
    return 0


def _quad_coverage(shape: tuple[int, int], box, angle: float) -> np.ndarray:
    """(H, W) float in [0, 1]: the anti-aliased coverage of the rectangle ``box`` (x0, y0,
    x1, y1 canvas pixels) turned by ``angle`` degrees about its centre (4× supersampled)."""
    import cv2

    x0, y0, x1, y1 = box
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    t = np.deg2rad(angle)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    corners = (np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64) - centre) @ rot.T + centre
    ss = 4
    m = np.zeros((shape[0] * ss, shape[1] * ss), np.uint8)
    cv2.fillPoly(m, [np.round(corners * ss).astype(np.int32)], 255)
    return cv2.resize(m.astype(np.float64) / 255, shape[::-1], interpolation=cv2.INTER_AREA)


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def _timing(cr, methods) -> dict[str, float]:
    image = render(cr.rig, cr.rig.rest_values(), size=1024, background=(255, 255, 255))
    out = {"image": f"{image.shape[1]}x{image.shape[0]}"}
    for name, d in methods.items():
        out[name] = round(median_time(lambda: d.decompose(image), repeat=3, warmup=0), 3)
    out["ratio learned / single-layer"] = round(out["learned (with completion)"] / out["single-layer"], 1)
    return out


def _exploded(stack: LayerStack) -> np.ndarray:
    """The stack's composite beside up to 15 of its layers (each over grey), 4 x 4 grid."""
    from bunraku.decompose.crop import place_on_canvas

    tiles = [composite(stack)]
    for l in stack.layers[:15]:
        c = place_on_canvas(l.texture, l.box, stack.width, stack.height).astype(np.float64)
        a = c[..., 3:] / 255.0
        tiles.append(np.round(c[..., :3] * a + 128 * (1 - a)).astype(np.uint8))
    while len(tiles) < 16:
        tiles.append(np.full_like(tiles[0], 255))
    small = [np.asarray(Image.fromarray(t).resize((t.shape[1] // 4, t.shape[0] // 4))) for t in tiles]
    return np.concatenate([np.concatenate(small[i:i + 4], 1) for i in range(0, 16, 4)], 0)


def _save_sheet(rows, path: Path) -> None:
    h = max(t.shape[0] for r in rows for t in r)
    def pad(t):
        return np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0)), constant_values=255)
    lines = [np.concatenate([pad(t) for t in r], 1) for r in rows]
    w = max(l.shape[1] for l in lines)
    lines = [np.pad(l, ((0, 0), (0, w - l.shape[1]), (0, 0)), constant_values=255) for l in lines]
    Image.fromarray(np.concatenate(lines, 0)).save(path)


if __name__ == "__main__":
    raise SystemExit(main())
