"""Training the segmentation network on renders of real rigs (CPU, minutes).

    python -m bunraku.train.stage1.train \\
        --samples ../shared/data/live2d-samples/cubism3 --cache /tmp/bunraku-decomp \\
        -o OUT.safetensors [--steps N --seed S --lr LR --tune-blocks K --init WEIGHTS]

(the shipped weights came from one such run: ``weights/MODEL_CARD.md``).

Trains only on Live2D original characters outside ``corpus.HELD_OUT_GROUPS``.
Augmentation per batch: left-right mirror (labels mirrored: ``_l`` <-> ``_r``), colour
replacement (random channel permutation and per-channel gain), the box jitter of
``dataset``. Loss: cross-entropy over character pixels, class weights 1/sqrt(frequency)
normalised to mean 1 and clipped to [0.2, 5]. The decoder trains at ``lr``, the tuned
encoder blocks at ``lr * ENCODER_LR``: they start from ImageNet and should move less."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from bunraku.decompose.learned.net import IN_CHANNELS, WIDTHS, SegNet, make_input
from bunraku.decompose.learned.weights import save_weights
from bunraku.rig.taxonomy import SUBCLASS_IDS, mirror_subclass
from bunraku.train.stage1.corpus import BACKGROUND, HELD_OUT_GROUPS, CorpusRig
from bunraku.train.stage1.dataset import INPUT, RENDER, build_samples
from bunraku.train.stage1.fit import add_common_args, cached, colour_draw, fit, training_rigs

ENCODER_LR = 0.1
MIRROR = torch.tensor([SUBCLASS_IDS.index(mirror_subclass(s)) for s in SUBCLASS_IDS] + [BACKGROUND])


def augment(x: torch.Tensor, y: torch.Tensor, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror half the batch; recolour it (channel permutation for a third, gains for all)."""
    x, y = x.clone(), y.clone()
    flip = torch.rand(x.shape[0], generator=g) < 0.5
    x[flip] = x[flip].flip(2)
    y[flip] = MIRROR[y[flip].flip(2).long()].to(y.dtype)
    rgb = x[..., :3].float()
    for i in range(x.shape[0]):
        perm, gain = colour_draw(g)
        rgb[i] = rgb[i][..., perm] * gain
    x[..., :3] = rgb.clamp(0, 255).round().to(torch.uint8)
    return x, y


def draw_order_table(rigs: list[CorpusRig]) -> dict[str, float]:
    """Mean rest draw position (0 back .. 1 front) of each subclass over ``rigs``;
    subclasses never seen get the mean of their class, else 0.5."""
    pos: dict[str, list[float]] = {}
    for cr in rigs:
        n = len(cr.rig.layers)
        for i, l in enumerate(cr.rig.layers):
            pos.setdefault(l.cls, []).append(i / max(n - 1, 1))
    table = {s: float(np.mean(v)) for s, v in pos.items()}
    for s in SUBCLASS_IDS:
        if s not in table:
            same = [v for k, v in table.items() if k.split("/")[0] == s.split("/")[0]]
            table[s] = float(np.mean(same)) if same else 0.5
    return {s: table[s] for s in SUBCLASS_IDS}


def class_weights(y: np.ndarray) -> torch.Tensor:
    counts = np.bincount(y[y != BACKGROUND].ravel(), minlength=len(SUBCLASS_IDS)).astype(np.float64)
    w = 1.0 / np.sqrt(np.maximum(counts, 1.0))
    w = w / w[counts > 0].mean()
    w[counts == 0] = 1.0
    return torch.tensor(np.clip(w, 0.2, 5.0), dtype=torch.float32)


def train(x: np.ndarray, y: np.ndarray, steps: int, batch: int, lr: float, seed: int,
          log_path: Path | None = None, init: Path | None = None, tune_blocks: int = 0) -> SegNet:
    """``init``: weights to start from (a warm-started run; it fixes ``tune_blocks``)."""
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    if init is not None:
        from bunraku.decompose.learned.weights import load_weights
        net, _ = load_weights(init)
    else:
        net = SegNet(len(SUBCLASS_IDS), IN_CHANNELS, WIDTHS, tune_blocks)
    enc = [p for p in net.encoder.parameters() if p.requires_grad]
    dec = [p for n, p in net.named_parameters() if p.requires_grad and not n.startswith("encoder.")]
    groups = [{"params": dec, "lr": lr}] + ([{"params": enc, "lr": lr * ENCODER_LR}] if enc else [])
    opt = torch.optim.AdamW(groups, lr=lr, weight_decay=1e-4)
    weights = class_weights(y)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)

    def batch_loss() -> torch.Tensor:
        idx = torch.randint(0, xt.shape[0], (batch,), generator=g)
        xb, yb = augment(xt[idx], yt[idx], g)
        target = yb.long()
        target[target == BACKGROUND] = -100
        return F.cross_entropy(net(make_input(xb)), target, weight=weights, ignore_index=-100)

    return fit(net, opt, steps, batch_loss, "train segnet", log_path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_common_args(ap, poses=32, steps=1200)
    ap.add_argument("--tune-blocks", type=int, default=5,
                    help="last encoder blocks fine-tuned (0: the ImageNet encoder stays frozen)")
    ap.add_argument("--init", type=Path, default=None, help="warm-start from these weights")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    train_rigs = training_rigs(args)

    def render_samples() -> dict[str, np.ndarray]:
        x, y, groups = build_samples(train_rigs, args.poses, args.seed,
                                     progress=lambda n: print(f"rendered {n}", file=sys.stderr))
        return {"X": x, "Y": y, "G": np.array(groups)}

    data = cached(args.cache / f"samples-i{INPUT}-r{RENDER}-p{args.poses}-s{args.seed}.npz", render_samples)
    x, y = data["X"], data["Y"]
    t_data = time.perf_counter() - t0
    net = train(x, y, args.steps, args.batch, args.lr, args.seed,
                args.output.with_suffix(".csv"), args.init, args.tune_blocks)
    meta = {
        "labels": list(SUBCLASS_IDS), "input": INPUT, "render": RENDER,
        "draw_order": draw_order_table(train_rigs),
        "trained_on": sorted({f"{r.folder}/{r.name}" for r in train_rigs}),
        "held_out_groups": list(HELD_OUT_GROUPS),
        "samples": int(x.shape[0]), "tune_blocks": net.tune_blocks, "steps": args.steps,
        "batch": args.batch, "lr": args.lr, "seed": args.seed, "poses": args.poses,
        "init": None if args.init is None else args.init.name,
    }
    # Times go to the log, not into the file: the same command must write the same bytes.
    times = {"data_seconds": round(t_data, 1), "train_seconds": round(time.perf_counter() - t0 - t_data, 1)}
    save_weights(net, meta, args.output)
    print(json.dumps({k: v for k, v in meta.items() if k not in ("draw_order", "trained_on")} | times))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
