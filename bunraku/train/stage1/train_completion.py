"""Training the completion network on the real rigs' hidden pixels (CPU, minutes).

    python -m bunraku.train.stage1.train_completion \\
        --samples ../shared/data/live2d-samples/cubism3 --cache /tmp/bunraku-decomp \\
        -o OUT.safetensors [--poses 6 --steps N --seed S --lr LR --threads 1]

Examples (``completion.samples_from_stack``) come from the ground-truth part stacks
(``corpus.gt_stack``) of Live2D original characters outside ``corpus.HELD_OUT_GROUPS``
at the rest pose and random poses, rendered at ``dataset.RENDER`` px. Augmentation per
batch: left-right mirror, colour replacement (channel permutation for a third,
per-channel gains)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from bunraku.decompose.learned.completion import CompletionNet, completion_loss, samples_from_stack
from bunraku.decompose.learned.weights import save_weights
from bunraku.train.stage1.corpus import HELD_OUT_GROUPS, gt_stack, random_pose
from bunraku.train.stage1.dataset import RENDER
from bunraku.train.stage1.fit import add_common_args, cached, colour_draw, fit, training_rigs


def build(rigs, poses: int, seed: int, progress=None) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for k, cr in enumerate(rigs):
        rng = np.random.default_rng([seed, k])
        for p in range(poses):
            values = cr.rig.rest_values() if p == 0 else random_pose(cr.rig, rng)
            x, y = samples_from_stack(gt_stack(cr.rig, values, RENDER))
            xs.append(x)
            ys.append(y)
        if progress is not None:
            progress(cr.name)
    return np.concatenate(xs), np.concatenate(ys)


def augment(x: torch.Tensor, y: torch.Tensor, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """x (B, 5, S, S), y (B, S, S) float in [0, 1]: mirror half, recolour all."""
    x, y = x.clone(), y.clone()
    flip = torch.rand(x.shape[0], generator=g) < 0.5
    x[flip], y[flip] = x[flip].flip(3), y[flip].flip(2)
    for i in range(x.shape[0]):
        perm, gain = colour_draw(g)
        x[i, :3] = (x[i, :3][perm] * gain.view(3, 1, 1)).clamp(0, 1)
    return x, y


def train(x: np.ndarray, y: np.ndarray, steps: int, batch: int, lr: float, seed: int,
          log_path: Path | None = None) -> CompletionNet:
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    net = CompletionNet()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)

    def batch_loss() -> torch.Tensor:
        idx = torch.randint(0, xt.shape[0], (batch,), generator=g)
        xb = xt[idx].float().div(255.0).permute(0, 3, 1, 2)
        yb = yt[idx].float().div(255.0)
        xb, yb = augment(xb, yb, g)
        return completion_loss(net(xb), yb, xb)

    return fit(net, opt, steps, batch_loss, "train completion", log_path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_common_args(ap, poses=6, steps=1000)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    train_rigs = training_rigs(args)
    data = cached(args.cache / f"completion-r{RENDER}-p{args.poses}-s{args.seed}.npz", lambda: dict(zip(
        "XY", build(train_rigs, args.poses, args.seed, progress=lambda n: print(f"stacked {n}", file=sys.stderr)))))
    x, y = data["X"], data["Y"]
    t_data = time.perf_counter() - t0
    net = train(x, y, args.steps, args.batch, args.lr, args.seed, args.output.with_suffix(".csv"))
    meta = {
        "render": RENDER, "trained_on": sorted({f"{r.folder}/{r.name}" for r in train_rigs}),
        "held_out_groups": list(HELD_OUT_GROUPS), "samples": int(x.shape[0]), "steps": args.steps,
        "batch": args.batch, "lr": args.lr, "seed": args.seed, "poses": args.poses,
    }
    # Times go to the log, not into the file: the same command must write the same bytes.
    times = {"data_seconds": round(t_data, 1), "train_seconds": round(time.perf_counter() - t0 - t_data, 1)}
    save_weights(net, meta, args.output)
    print(json.dumps({k: v for k, v in meta.items() if k != "trained_on"} | times))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
