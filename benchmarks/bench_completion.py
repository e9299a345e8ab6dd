"""Completion of hidden regions on held-out characters: the learned shape completion
against the classical floor (the convex hull), given the true visible cut of each layer.

    .venv/bin/python benchmarks/bench_completion.py [--weights W] [--samples DIR] [--cache DIR]

Cases: every part layer with something in front of it (``completion.layer_cases``) of
the held-out ground-truth stacks of ``bench_stage1`` (held-out originals and the
third-party samples, rest + 2 random poses, 512 px; rendered and cached by that
benchmark's ``--precompute`` when absent). Given the layer's true visible pixels and the
true region covered in front, each method predicts where the layer continues. Figures:
IoU of the predicted against the true hidden region (pooled over all layers, and the
mean per layer), with the ratio learned / classical, and the pull-push colour's L1
(0..1) on the true hidden pixels, which both methods use. Writes
``out/bench_completion.json``."""

from __future__ import annotations

import argparse
import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np

from bunraku.decompose.fill import pull_push
from bunraku.decompose.learned import completion
from bunraku.decompose.learned.completion import CompletionNet, layer_cases
from bunraku.decompose.learned.infer import COMPLETION_NAME, hull_mask, shipped_weights
from bunraku.decompose.learned.weights import load_weights

REPO = Path(__file__).resolve().parents[1]


def classical(rgb: np.ndarray, visible: np.ndarray, covered: np.ndarray) -> np.ndarray:
    return hull_mask(visible) & covered


def score(cases, method) -> dict:
    inter = union = 0
    per_case = []
    for rgb, visible, covered, true_shape in cases:
        shape = method(rgb, visible, covered)
        hidden = true_shape & covered
        i, u = int((shape & hidden).sum()), int((shape | hidden).sum())
        inter, union = inter + i, union + u
        if u:
            per_case.append(i / u)
    return {"shape_iou_pooled": inter / max(union, 1), "shape_iou_mean": float(np.mean(per_case)),
            "cases": len(cases)}


def colour_l1(cases) -> tuple[float, int]:
    """Mean absolute error (0..1) of the pull-push colour on the true hidden pixels."""
    err, n = 0.0, 0
    for rgb, visible, covered, true_shape in cases:
        hidden = true_shape & covered
        if hidden.any():
            fill = pull_push(rgb.astype(np.float64), visible)
            err += float(np.abs(fill[hidden] - rgb[hidden]).sum()) / 255.0 / 3
            n += int(hidden.sum())
    return err / max(n, 1), n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--samples", type=Path, default=REPO.parent / "shared/data/live2d-samples/cubism3")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bunraku-decomp"))
    ap.add_argument("--out", type=Path, default=REPO / "out")
    args = ap.parse_args()
    weights = args.weights or shipped_weights(COMPLETION_NAME)
    if weights is None:
        print("no completion weights shipped or given")
        return 0
    net, _ = load_weights(weights, CompletionNet)
    folder = args.cache / "bench-stage1"
    if not any(folder.glob("*.pkl")):
        if not args.samples.is_dir():
            print(f"{args.samples} is absent: this benchmark needs the Live2D samples")
            return 0
        subprocess.run([sys.executable, str(REPO / "benchmarks/bench_stage1.py"), "--precompute",
                        "--samples", str(args.samples), "--cache", str(args.cache)], check=True)
    cases = []
    for path in sorted(folder.glob("*.pkl")):
        gt, _ = pickle.loads(path.read_bytes())
        cases += layer_cases(gt)
    methods = {
        "classical (convex hull)": classical,
        "learned": lambda rgb, v, c: completion.predict(net, rgb, v, c),
    }
    res = {name: score(cases, m) for name, m in methods.items()}
    base, ours = res["classical (convex hull)"], res["learned"]
    res["ratio learned / classical"] = {k: ours[k] / base[k] for k in ("shape_iou_pooled", "shape_iou_mean")}
    res["pull-push colour L1 on hidden"], n = colour_l1(cases)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_completion.json").write_text(json.dumps(res, indent=1))
    print("| method | hidden-shape IoU (pooled) | hidden-shape IoU (mean per layer) |")
    print("|---|---|---|")
    for name in methods:
        r = res[name]
        print(f"| {name} | {r['shape_iou_pooled']:.3f} | {r['shape_iou_mean']:.3f} |")
    r = res["ratio learned / classical"]
    print(f"| ratio | {r['shape_iou_pooled']:.2f} | {r['shape_iou_mean']:.2f} |")
    print(f"{base['cases']} layers, {n} hidden pixels; pull-push colour L1 on them "
          f"{res['pull-push colour L1 on hidden']:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
