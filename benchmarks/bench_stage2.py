"""Stage 2 per-character wall clock, phase by phase (paper Tab. "Stage 2 per-character
wall clock"), on a 19-layer character of ~1,900 tokens built from the example PSD; the
13 forward passes in fp32 and under bf16 autocast with the bf16-vs-fp32 prediction gap;
and peak activation memory against T.

    .venv/bin/python benchmarks/bench_stage2.py [--reps 3] [--no-memory]

Figures are medians of ``--reps`` runs. Baselines measured in the same run: the paper's
untrained 5.1 M architecture for the forwards (``docs/stack.md``: 2.44 s
fp32 and 0.79 s bf16 for T = 1,873), and the paper's 1.39 s A800 total for this size of
character (printed for reference, not re-measured).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _util import median_time

from bunraku.animate.data import MOVE_GATE

TARGET_S = 1.0
PAPER_GPU_TOTAL_S = 1.39


def nineteen_layer_stack():
    """The example PSD's stack, its 19 largest layers kept in their order."""
    from bunraku.decompose.load import load_layer_stack
    from bunraku.example import files

    stack = load_layer_stack(files.example_psd_path())
    keep = sorted(sorted(range(len(stack.layers)), key=lambda i: -int((stack.layers[i].texture[..., 3] > 4).sum()))[:19])
    return dataclasses.replace(stack, layers=[stack.layers[i] for i in keep])


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def memory_probe(T: int) -> None:
    """Child process: peak resident-memory growth during one no-grad forward of the
    5.1 M model at T tokens, sampled every millisecond (large tensors are mmapped by the
    allocator and returned on free, so resident memory follows live activations)."""
    import threading

    from bunraku.animate.model import KeyposeTransformer, ModelConfig

    torch.set_num_threads(2)
    m = KeyposeTransformer(ModelConfig()).eval()
    L = max(1, T // 100)
    args = (torch.rand(1, T, 2) * 2 - 1, (torch.arange(T) * L // T)[None], torch.ones(1, T, dtype=torch.bool),
            torch.tensor([L]), torch.randn(1, L, 384), torch.tensor([0]), torch.tensor([1.0]))
    peak, done = [0.0], threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], _rss_mib())
            time.sleep(0.001)

    with torch.no_grad():
        base = _rss_mib()
        th = threading.Thread(target=sample)
        th.start()
        m(*args)
        done.set()
        th.join()
    print(json.dumps({"T": T, "peak_mib": peak[0] - base}))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--checkpoint", default=None, help="Stage 2 checkpoint (default: the shipped one)")
    ap.add_argument("--probe", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.probe:
        memory_probe(a.probe)
        return 0

    from bunraku.animate.appearance import FeatureCache, get_encoder
    from bunraku.animate.checkpoint import load
    from bunraku.animate.data import character_from_rig
    from bunraku.animate.infer import animate_rig, keypose_plan, predict_passes
    from bunraku.animate.model import KeyposeTransformer, ModelConfig
    from bunraku.pipeline import rig_from_stack
    from bunraku.rig.bundle import save

    torch.set_num_threads(2)
    stack = nineteen_layer_stack()
    ckpt = load(a.checkpoint)
    enc = get_encoder(ckpt.encoder)
    rig, static, _ = rig_from_stack(stack)
    T = sum(l.mesh.vertex_count for l in rig.layers)
    print(f"character: {len(rig.layers)} layers, T = {T} tokens, canvas {rig.canvas.width}x{rig.canvas.height}")

    phases = {}
    phases["mesh construction"] = median_time(lambda: rig_from_stack(stack), a.reps, warmup=0)
    from bunraku.recognize import label_rig, shipped

    def load_recogniser():
        from bunraku.animate import appearance

        shipped.cache_clear()
        appearance._ENCODERS.clear()  # the encoder too: a CLI run builds it once
        shipped()

    phases["load the recogniser, the segmentation network and the encoder"] = median_time(
        load_recogniser, a.reps, warmup=0)
    phases["layer recognition (every layer from pixels)"] = median_time(
        lambda: label_rig(rig, "pixels", skip=static), a.reps, warmup=1)
    feats = FeatureCache(enc).features([l.texture for l in rig.layers])
    phases["appearance features"] = median_time(lambda: FeatureCache(enc).features([l.texture for l in rig.layers]), a.reps, warmup=0)
    char = character_from_rig(rig, "bench", feats, with_records=False)
    passes = []
    for pid, p, keys in keypose_plan(rig, ckpt.vocab):
        passes += [(pid, 2.0 * (k - p.min) / (p.max - p.min) - 1.0) for k in keys]
    phases[f"{len(passes)} forward passes (shipped, fp32)"] = median_time(lambda: predict_passes(ckpt.model, ckpt.vocab, char, passes), a.reps, warmup=0)
    phases[f"{len(passes)} forward passes (shipped, bf16)"] = median_time(
        lambda: predict_passes(ckpt.model, ckpt.vocab, char, passes, bf16=True), a.reps, warmup=0)
    from bunraku.animate.closure import EYE_PARAMS, with_eye_closure

    shut = [np.zeros((len(char.vertices), 2), np.float32) for _ in EYE_PARAMS]
    phases["geometric blink (both eyes' shut keys)"] = median_time(
        lambda: [with_eye_closure(char.vertices, char.starts, char.cls, pid, o) for pid, o in zip(EYE_PARAMS, shut)],
        a.reps, warmup=1)
    animated = animate_rig(rig, ckpt, static, eye_closure=True)
    with tempfile.TemporaryDirectory() as d:
        phases["write bundle"] = median_time(lambda: save(animated, Path(d) / "x.bunraku", overwrite=True), a.reps, warmup=0)
    # The shipped model has no appearance term (``animate_rig`` runs no encoder for it);
    # the paper-size model below has one.
    app = phases["appearance features"] if ckpt.model.cfg.appearance else 0.0
    # per character, as for the checkpoint: loading the models is once a process (printed apart)
    load_s = phases.pop("load the recogniser, the segmentation network and the encoder")
    rest = (phases["mesh construction"] + phases["layer recognition (every layer from pixels)"]
            + phases["geometric blink (both eyes' shut keys)"] + phases["write bundle"])
    n = len(passes)
    total = rest + app + phases[f"{n} forward passes (shipped, fp32)"]
    total_bf16 = rest + app + phases[f"{n} forward passes (shipped, bf16)"]

    # The paper's 5.1 M architecture (untrained; EfficientNet width for φ) on the same tokens.
    big = KeyposeTransformer(ModelConfig(vocab_size=len(ckpt.vocab), appearance_dim=enc.dim)).eval()
    phases[f"{len(passes)} forward passes (5.1 M paper size, fp32)"] = median_time(
        lambda: predict_passes(big, ckpt.vocab, char, passes), a.reps, warmup=0)
    phases[f"{len(passes)} forward passes (5.1 M paper size, bf16)"] = median_time(
        lambda: predict_passes(big, ckpt.vocab, char, passes, bf16=True), a.reps, warmup=0)

    big_total = rest + phases["appearance features"] + phases[f"{n} forward passes (5.1 M paper size, fp32)"]
    big_bf16 = rest + phases["appearance features"] + phases[f"{n} forward passes (5.1 M paper size, bf16)"]

    print("\n| phase | seconds |\n|---|---|")
    for k, v in phases.items():
        unused = k == "appearance features" and not ckpt.model.cfg.appearance
        print(f"| {k}{' (paper-size model only: the shipped one has no appearance term)' if unused else ''} | {v:.3f} |")
    print(f"| **total, shipped model, fp32** | **{total:.3f}** |")
    print(f"| **total, shipped model, bf16** | **{total_bf16:.3f}** |")
    print(f"| total, 5.1 M paper size, fp32 | {big_total:.3f} |")
    print(f"| total, 5.1 M paper size, bf16 | {big_bf16:.3f} |")
    print(f"\nonce a process, not in the totals: loading the recogniser, the segmentation network and the "
          f"appearance encoder {load_s:.3f} s (and the Stage 2 checkpoint, as before)")
    print(f"target <= {TARGET_S:.1f} s: fp32 total is {total / TARGET_S:.2f}x the target, "
          f"bf16 {total_bf16 / TARGET_S:.2f}x; the paper's A800 total for its 19-layer character: "
          f"{PAPER_GPU_TOTAL_S} s (ratio to ours fp32 {total / PAPER_GPU_TOTAL_S:.2f}).")

    for name, model in (("shipped", ckpt.model), ("5.1 M", big)):
        f32 = predict_passes(model, ckpt.vocab, char, passes)
        b16 = predict_passes(model, ckpt.vocab, char, passes, bf16=True)
        scale = max(float(np.abs(x).max()) for x in f32)
        gap = max(float(np.abs(x - y).max()) for x, y in zip(f32, b16))
        cos, cos_moving = [], []
        for x, y in zip(f32, b16):
            n = np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1)
            c = (x * y).sum(1) / np.maximum(n, 1e-30)
            ok = n > 0
            # The metric's moving vertices: a near-still vertex's direction is rounding noise.
            moving = ok & (np.linalg.norm(x, axis=1) > MOVE_GATE)
            cos.append(float(c[ok].min()) if ok.any() else 1.0)
            cos_moving.append(float(c[moving].min()) if moving.any() else 1.0)
        print(f"bf16 vs fp32 ({name}): max |Δ| {gap:.2e} frame units = {gap / scale:.2%} of the largest "
              f"predicted offset; worst per-vertex direction cosine {min(cos):.4f} over every vertex, "
              f"{min(cos_moving):.4f} over those it moves by more than the metric's gate ({MOVE_GATE} frame units)")

    if not a.no_memory:
        print("\npeak activation memory of one forward, 5.1 M model, fp32, SDPA (resident growth):")
        print("| T | MiB |\n|---|---|")
        rows = []
        for t in (1052, 1873, 3200, 5476):
            r = subprocess.run([sys.executable, __file__, "--probe", str(t)], capture_output=True, text=True, check=True)
            rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
            print(f"| {t} | {rows[-1]['peak_mib']:.0f} |")
        g = rows[-1]["peak_mib"] / max(rows[0]["peak_mib"], 1e-9)
        print(f"T grows {5476 / 1052:.1f}x, memory {g:.1f}x (linear would be 5.2x, quadratic 27x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
