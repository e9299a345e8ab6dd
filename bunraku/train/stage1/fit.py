"""What the decomposer's two trainers (``train``, ``train_completion``) share: their
command-line options, their training rigs, the cached examples and the optimisation loop
(progress bar, CSV loss log)."""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm


def add_common_args(ap: argparse.ArgumentParser, poses: int, steps: int) -> None:
    """The options of both trainers, with their defaults (``poses``, ``steps``: the shipped
    run's)."""
    ap.add_argument("--samples", required=True, type=Path, help="live2d-samples/cubism3 folder")
    ap.add_argument("--cache", required=True, type=Path, help="folder for imported bundles and samples")
    ap.add_argument("-o", "--output", required=True, type=Path, help="weights file (.safetensors)")
    ap.add_argument("--poses", type=int, default=poses, help="poses per rig (first = rest)")
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)


def training_rigs(args: argparse.Namespace):
    """The Live2D original characters outside ``corpus.HELD_OUT_GROUPS`` among the
    samples (imported into ``args.cache`` once)."""
    from bunraku.train.stage1.corpus import HELD_OUT_GROUPS, import_samples

    args.cache.mkdir(parents=True, exist_ok=True)
    rigs = import_samples(args.samples, args.cache / "bundles",
                          progress=lambda n: print(f"imported {n}", file=sys.stderr))
    return [r for r in rigs if r.original and r.group not in HELD_OUT_GROUPS]


def colour_draw(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """One sample's colour replacement: (channel permutation, identity for two thirds of
    the samples; per-channel gains in [0.75, 1.25])."""
    perm = torch.randperm(3, generator=g) if torch.rand(1, generator=g) < 1 / 3 else torch.arange(3)
    return perm, 0.75 + 0.5 * torch.rand(3, generator=g)


def cached(path: Path, make: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The arrays in ``path`` (.npz), made by ``make()`` and saved there the first time."""
    if path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    arrays = make()
    np.savez(path, **arrays)
    return arrays


def fit(net: nn.Module, opt: torch.optim.Optimizer, steps: int, batch_loss: Callable[[], torch.Tensor],
        desc: str, log_path: Path | None = None) -> nn.Module:
    """``steps`` steps of ``opt`` under a one-cycle schedule (10% warm-up) peaking at each
    parameter group's lr; ``batch_loss()`` draws a batch and returns its loss. Writes
    (step, loss) rows to ``log_path``; returns ``net`` in eval mode."""
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=[g["lr"] for g in opt.param_groups],
                                                total_steps=steps, pct_start=0.1)
    rows = []
    net.train()
    bar = tqdm(range(steps), desc=desc, unit="step")
    for step in bar:
        loss = batch_loss()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        rows.append((step, loss.item()))
        bar.set_postfix(loss=f"{rows[-1][1]:.3f}")
    if log_path is not None:
        with open(log_path, "w", newline="") as f:
            csv.writer(f).writerows([("step", "loss"), *rows])
    net.eval()
    return net
