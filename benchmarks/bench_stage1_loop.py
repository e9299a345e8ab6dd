"""End to end: a held-out character's rendered loops, rigged by us, against its true rig.

    .venv/bin/python benchmarks/bench_stage1_loop.py [--samples DIR] [--cache DIR] [--frames 12]

For each held-out rig (``corpus.HELD_OUT_GROUPS`` and the third-party samples, never
trained on by Stage 1; the third-party ones are never trained on by Stage 2 either) its
rest pose is rendered at 512 px over white: that image is the illustration. It is rigged
five ways and every rig plays the same loops (rest -> max -> rest -> min -> rest of each
preview parameter the rigs share, ``--frames`` frames each), scored frame by frame
against the true rig's loop (PSNR and SSIM over white):

- ``still image``: the illustration itself held still, the floor any motion must beat;
- ``single layer + Stage 2``: the trivial stack through the shipped Stage 2;
- ``learned Stage 1, classical completion + Stage 2``: the same with the convex-hull
  completion in place of the learned one;
- ``learned Stage 1 + Stage 2``: ``bunraku rig illustration.png``;
- ``true layers + Stage 2``: the ground-truth layers at rest (``corpus.gt_stack``: the
  rig's drawables merged by part, which recompose the render) through the same Stage 2:
  the upper bound for any decomposer with this Stage 2 (the paper's App.
  "Cross-Decomposer").

Frame 0 of every loop is the rest pose: its scores are the paper's rest-pose control
(how well the rig reproduces the illustration before anything moves). The shipped Stage 2
was trained on the held-out originals; for a clean split pass ``--checkpoint`` a Stage 2
trained without them (``bunraku train ... --exclude hiyori haruto koharu rice``): the
groups its record says it left out count as never trained on. Also times
``bunraku rig`` on a 1024 px illustration end to end (read, decompose, mesh, Stage 2,
write the bundle; median of 3) against the same run from the true layers (no Stage 1)
as the baseline. Needs the Live2D samples (``../shared/data``); writes
``out/bench_stage1_loop.json`` and a contact sheet.
"""

from __future__ import annotations

import argparse
import itertools
import json
import tempfile
from pathlib import Path

import numpy as np
from _util import median_time
from PIL import Image

from bunraku.animate.checkpoint import load as load_checkpoint
from bunraku.animate.infer import animate_rig
from bunraku.bench.run import SIZE, WHITE, frame_scores, loop_frames, loop_params
from bunraku.decompose import write_stack
from bunraku.decompose.flat import decompose_image, make_decomposer
from bunraku.decompose.learned import LearnedDecomposer
from bunraku.pipeline import PREVIEW_PARAMS, animate_to_bundle, rig_from_stack
from bunraku.render import render
from bunraku.train.stage1.corpus import HELD_OUT_GROUPS, gt_stack, import_samples

REPO = Path(__file__).resolve().parents[1]
# SIZE, WHITE, loop_frames, frame_scores, loop_params: the library's (``bunraku bench``
# plays the same loops and scores them the same way)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=Path, default=REPO.parent / "shared/data/live2d-samples/cubism3")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bunraku-decomp"))
    ap.add_argument("--checkpoint", type=Path, default=None, help="Stage 2 checkpoint (default: shipped)")
    ap.add_argument("--frames", type=int, default=12, help="frames per parameter loop (default 12)")
    ap.add_argument("--out", type=Path, default=REPO / "out")
    ap.add_argument("--limit", type=int, default=None)
    args = ap.parse_args()
    if not args.samples.is_dir():
        print(f"{args.samples} is absent: this benchmark needs the Live2D samples")
        return 0
    ckpt = load_checkpoint(args.checkpoint)
    unseen = set(ckpt.record.get("excluded_groups", []))
    rigs = import_samples(args.samples, args.cache / "bundles")
    held = [r for r in rigs if r.group in HELD_OUT_GROUPS or not r.original][: args.limit]
    decomposers = {"single layer + Stage 2": make_decomposer("single"),
                   "learned Stage 1, classical completion + Stage 2":
                       LearnedDecomposer.load(completion_path=False),
                   "learned Stage 1 + Stage 2": make_decomposer("learned")}
    methods = ["still image", *decomposers, "true layers + Stage 2"]
    cases, sheet = [], []
    for cr in held:
        true_rig = cr.rig
        rest = true_rig.rest_values()
        image = render(true_rig, rest, SIZE, WHITE)
        stacks = {n: decompose_image(image, d) for n, d in decomposers.items()}
        stacks["true layers + Stage 2"] = gt_stack(true_rig, rest, SIZE)
        rigs_by = {}
        for n, st in stacks.items():
            base, static, _ = rig_from_stack(st)
            rigs_by[n] = animate_rig(base, ckpt, static)
        params = loop_params(true_rig, list(rigs_by.values()), PREVIEW_PARAMS)
        truth = loop_frames(true_rig, params, args.frames)
        case = {"rig": f"{cr.folder}/{cr.name}", "stage2_trained_on_it": cr.original and cr.group not in unseen,
                "original": cr.original,
                "params": params, "layers": {n: len(r.layers) for n, r in rigs_by.items()}}
        case["still image"] = frame_scores([image[..., :3]] * len(truth), truth, args.frames)
        shown = {}
        for n, r in rigs_by.items():
            pred = loop_frames(r, params, args.frames)
            case[n] = frame_scores(pred, truth, args.frames)
            shown[n] = pred
        cases.append(case)
        print(f"{case['rig']}: " + "  ".join(
            f"{n}: rest {case[n]['rest_psnr']:.1f} dB anim {case[n]['anim_psnr']:.1f} dB / {case[n]['anim_ssim']:.3f}"
            for n in methods), flush=True)
        k = args.frames // 4  # the first loop's extreme (max) frame
        sheet.append([truth[k], *(shown[n][k] for n in rigs_by)])

    summary = {}
    for label, keep in (("held-out originals, Stage 2 trained on them", lambda c: c["stage2_trained_on_it"]),
                        ("held-out originals, never trained on by either stage",
                         lambda c: c["original"] and not c["stage2_trained_on_it"]),
                        ("third-party (never trained on by either stage)", lambda c: not c["original"]),
                        ("all", lambda c: True)):
        sel = [c for c in cases if keep(c)]
        if sel:
            summary[label] = {m: {f: float(np.median([c[m][f] for c in sel]))
                                  for f in ("rest_psnr", "rest_ssim", "anim_psnr", "anim_ssim")}
                              | {"cases": len(sel)} for m in methods}
    timing = _timing(held[0], ckpt) if held else {}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_stage1_loop.json").write_text(json.dumps(
        {"summary": summary, "timing_s": timing, "cases": cases, "frames": args.frames}, indent=1))
    if sheet:
        rows = [np.concatenate(r, 1) for r in sheet]
        w = max(r.shape[1] for r in rows)
        rows = [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
        Image.fromarray(np.concatenate(rows, 0)).resize((w // 2, sum(r.shape[0] for r in rows) // 2)).save(
            args.out / "bench_stage1_loop_sheet.png")
    for label, per in summary.items():
        print(f"\n## {label} ({next(iter(per.values()))['cases']} rigs; medians)")
        print("| method | rest PSNR | rest SSIM | animated PSNR | animated SSIM |\n|---|---|---|---|---|")
        for m, s in per.items():
            print(f"| {m} | {s['rest_psnr']:.2f} | {s['rest_ssim']:.3f} | {s['anim_psnr']:.2f} | {s['anim_ssim']:.3f} |")
    print(f"\n`bunraku rig` on a 1024 px illustration, median of 3 (s): {timing}")
    return 0


def _timing(cr, ckpt) -> dict:
    """Seconds for ``bunraku rig`` on a 1024 px PNG (read, Stage 1, mesh, Stage 2, write)
    and, as the baseline, on the same character's true layers (no Stage 1)."""
    image = render(cr.rig, cr.rig.rest_values(), 1024, WHITE)
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(tmp) / "illustration.png"
        Image.fromarray(image).save(png)
        layers = Path(tmp) / "layers"
        write_stack(gt_stack(cr.rig, cr.rig.rest_values(), 1024), layers)
        out = {"image": f"{image.shape[1]}x{image.shape[0]}"}
        runs = itertools.count()  # each run writes a new bundle (animate_to_bundle never overwrites)
        for name, src in (("flat illustration (Stage 1 + 2)", png), ("true layers (Stage 2 only)", layers)):
            out[name] = round(median_time(
                lambda: animate_to_bundle(src, Path(tmp) / f"{src.stem}{next(runs)}.bunraku", ckpt.path),
                repeat=3, warmup=0), 2)
    out["ratio flat / layers"] = round(out["flat illustration (Stage 1 + 2)"] / out["true layers (Stage 2 only)"], 2)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
