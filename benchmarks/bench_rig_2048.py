"""``bunraku rig`` on a 2048 x 2048 illustration, phase by phase, with memory, idle and
with a competing process (issue #26, item 4: <= 8 s on 2 cores).

    .venv/bin/python benchmarks/bench_rig_2048.py [--reps 3] [--busy] [--config NAME]

The illustration: the built-in example's flat PNG (``example_flat_png_path``) scaled to
2048 px high (Lanczos) and centred on a white 2048² canvas: opaque, so the gate has a
background to take off. Phases, as ``bunraku rig`` runs them (``pipeline.prepare`` then
``pipeline.animate`` then ``rig.bundle.save``): read (the PNG), load (the segmentation
and completion weights), gate, segmentation, split, completion (the learned decomposer's
own timings, ``LearnedDecomposer.timings``), eyes (the rest of ``decompose_image``: the
eyes rebuilt by ``decompose.eyes``), mesh (``pipeline.rig_from_stack``), Stage 2
(``pipeline.animate``: labels, checkpoint, 13 forward passes, blink, sway, structural
keys) and bundle write; plus ``bunraku rig`` itself in a fresh process (imports included),
the figure the 8 s target is about. Each figure is the median of ``--reps`` runs after one
warm-up run; memory is each phase's peak resident set (RSS sampled every 2 ms by a
thread; NumPy, OpenCV and PyTorch buffers alike), as MiB above the RSS at the phase's
start and as the process's RSS.

Baseline measured in the same run: the same phases on the example at its own size (480 x
640 over white), so each 2048² figure prints as a multiple of it; and each as a share of
the 8 s target.

Thread configurations, each in a fresh process (the settings must be in the environment
before PyTorch loads): ``policy``, what the CLI does (``bunraku.threads``), and
``default``, the libraries' own defaults (``BUNRAKU_THREADS=0``); on request ``one``, a
single thread (``BUNRAKU_THREADS=1``). ``--busy``: the same again
with one competing CPU-bound process spinning for the whole run (a laptop with one other
busy program), and each figure's slowdown against the idle run; with one of N cores
taken, a fair share is a slowdown of at most N / (N - 1).

Writes ``out/bench_rig_2048.json``. The machine's load average is printed at the start
of each configuration: on a shared machine, "idle" means no competitor of ours.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGET_S = 8.0
SIZE = 2048
PHASES = ("read", "load", "gate", "segmentation", "split", "completion", "eyes", "mesh", "stage2", "write")
CONFIGS = {"policy": {}, "default": {"BUNRAKU_THREADS": "0"}, "one": {"BUNRAKU_THREADS": "1"}}
DEFAULT_CONFIGS = ("policy", "default")
SPIN = "while True: pass"


def make_inputs(folder: Path) -> dict[str, Path]:
    """The 2048² illustration and the baseline (the example at its own size), both over
    white, as PNG files in ``folder``."""
    from PIL import Image

    from bunraku.example import example_flat_png_path

    ex = Image.open(example_flat_png_path()).convert("RGBA")
    small = Image.new("RGBA", ex.size, (255, 255, 255, 255))
    small.alpha_composite(ex)
    s = SIZE / max(ex.size)
    big_char = ex.resize((round(ex.width * s), round(ex.height * s)), Image.LANCZOS)
    big = Image.new("RGBA", (SIZE, SIZE), (255, 255, 255, 255))
    big.alpha_composite(big_char, ((SIZE - big_char.width) // 2, (SIZE - big_char.height) // 2))
    out = {"2048": folder / "illustration-2048.png", "example": folder / "example-640.png"}
    big.convert("RGB").save(out["2048"])
    small.convert("RGB").save(out["example"])
    return out


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class RssSampler:
    """Resident set size every ``period`` s in a thread: ``peak(t0, t1)``."""

    def __init__(self, period: float = 0.002):
        self.samples: list[tuple[float, float]] = []
        self.period, self._stop = period, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append((time.perf_counter(), _rss_mib()))
            time.sleep(self.period)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def peak(self, t0: float, t1: float) -> tuple[float, float]:
        """(peak RSS within [t0, t1], RSS at t0), MiB."""
        inside = [r for t, r in self.samples if t0 <= t <= t1]
        before = [r for t, r in self.samples if t <= t0]
        start = before[-1] if before else (inside[0] if inside else _rss_mib())
        return max(inside + [start]), start


def one_run(path: Path, out_dir: Path, sampler: RssSampler) -> dict[str, tuple[float, float, float]]:
    """phase -> (seconds, peak MiB above the phase's start, peak RSS MiB) for one
    ``bunraku rig`` of ``path``, as ``pipeline.animate_to_bundle`` does it."""
    from bunraku.decompose.flat import decompose_image
    from bunraku.decompose.image import read_image
    from bunraku.decompose.learned import LearnedDecomposer
    from bunraku.pipeline import Prepared, animate, rig_from_stack
    from bunraku.rig.bundle import save

    spans: dict[str, tuple[float, float]] = {}

    def timed(name, fn):
        t = time.perf_counter()
        r = fn()
        spans[name] = (t, time.perf_counter())
        return r

    image, _ = timed("read", lambda: read_image(path))
    d = timed("load", LearnedDecomposer.load)
    t = time.perf_counter()
    stack = decompose_image(image, d)
    end = time.perf_counter()
    for name in ("gate", "segmentation", "split", "completion"):  # back to back from t
        spans[name] = (t, t + d.timings[name])
        t += d.timings[name]
    spans["eyes"] = (t, end)  # the rest of decompose_image: the eyes rebuilt, if it does
    rig, static, notes = timed("mesh", lambda: rig_from_stack(stack))
    fields = Prepared.__dataclass_fields__
    extra = {"stage1": getattr(stack, "decomposed", True)} if "stage1" in fields else {}
    prepared = Prepared(rig, static, notes, **extra)
    rig = timed("stage2", lambda: animate(prepared))
    timed("write", lambda: save(rig, out_dir / "bench.bunraku", overwrite=True))
    time.sleep(3 * sampler.period)  # a sample after the last phase
    out = {}
    for name, (t0, t1) in spans.items():
        peak, start = sampler.peak(t0, t1)
        out[name] = (t1 - t0, peak - start, peak)
    out["layers"] = (float(len(rig.layers)), 0.0, 0.0)
    return out


def child(inputs: dict[str, str], reps: int) -> dict:
    """In a fresh process: the thread policy as the CLI applies it, then the phases of
    every input, ``reps`` runs after a warm-up; medians."""
    from bunraku import threads

    n = threads.configure()
    import cv2
    import torch

    res = {"threads": {"bunraku": n, "torch": torch.get_num_threads(), "cv2": cv2.getNumThreads(),
                       "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "")}}
    with tempfile.TemporaryDirectory() as tmp, RssSampler() as sampler:
        for key, path in inputs.items():
            runs = [one_run(Path(path), Path(tmp), sampler) for _ in range(reps + 1)][1:]
            res[key] = {p: [statistics.median(r[p][i] for r in runs) for i in range(3)] for p in runs[0]}
            res[key]["all_totals"] = [sum(r[p][0] for p in PHASES) for r in runs]
    return res


def cli_times(path: Path, env: dict, reps: int) -> list[float]:
    """Wall seconds of ``bunraku rig PATH`` in fresh processes (after one warm-up run, so
    the files are in the page cache)."""
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(reps + 1):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "bunraku", "rig", str(path), "-o", f"{tmp}/x.bunraku", "--force"],
                           env=env, check=True, capture_output=True, cwd=REPO)
            if i:
                times.append(time.perf_counter() - t)
    return times


def measure(config: str, inputs: dict[str, Path], reps: int, busy: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "BUNRAKU_THREADS"} | CONFIGS[config]
    spinner = subprocess.Popen([sys.executable, "-c", SPIN]) if busy else None
    try:
        load = os.getloadavg()
        r = subprocess.run([sys.executable, __file__, "--child", json.dumps({k: str(v) for k, v in inputs.items()}),
                            "--reps", str(reps)], env=env, check=True, capture_output=True, text=True, cwd=REPO)
        res = json.loads(r.stdout.strip().splitlines()[-1])
        res["cli"] = cli_times(inputs["2048"], env, reps)
        res["load_avg"] = load
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.wait()
    return res


def report(config: str, idle: dict, busy: dict | None, cores: int) -> None:
    th = idle["threads"]
    print(f"\n## {config}: bunraku threads {th['bunraku'] or 'library defaults'}, torch {th['torch']}, "
          f"OpenCV {th['cv2']}, OMP_WAIT_POLICY={th['OMP_WAIT_POLICY'] or 'unset'}; "
          f"load average at the start {', '.join(f'{x:.2f}' for x in idle['load_avg'])}"
          + (f" (busy run: {', '.join(f'{x:.2f}' for x in busy['load_avg'])})" if busy else ""))
    big, small = idle["2048"], idle["example"]
    print(f"{int(big['layers'][0])} layers at 2048², {int(small['layers'][0])} at the example's own size\n")
    head = "| phase | 2048² s | share of 8 s | x example (640 px) | peak MiB (+ over start) |"
    line = "|---|---|---|---|---|"
    if busy:
        head += " busy s | busy / idle |"
        line += "---|---|"
    print(head + "\n" + line)
    for p in PHASES:
        s, grow, peak = big[p]
        row = f"| {p} | {s:.3f} | {s / TARGET_S:.2f} | {s / max(small[p][0], 1e-9):.1f} | {peak:.0f} (+{grow:.0f}) |"
        if busy:
            b = busy["2048"][p][0]
            row += f" {b:.3f} | {b / max(s, 1e-9):.2f} |"
        print(row)
    tot, tot_small = statistics.median(big["all_totals"]), statistics.median(small["all_totals"])
    row = f"| **all phases** | **{tot:.3f}** | {tot / TARGET_S:.2f} | {tot / tot_small:.1f} | |"
    if busy:
        b = statistics.median(busy["2048"]["all_totals"])
        row += f" **{b:.3f}** | **{b / tot:.2f}** |"
    print(row)
    cli = statistics.median(idle["cli"])
    row = f"| **`bunraku rig`, fresh process** | **{cli:.3f}** | {cli / TARGET_S:.2f} | | |"
    if busy:
        b = statistics.median(busy["cli"])
        row += f" **{b:.3f}** | **{b / cli:.2f}** |"
    print(row)
    if busy:
        print(f"\nfair share with one of {cores} cores taken: busy / idle <= {cores / max(cores - 1, 1):.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--busy", action="store_true", help="also with one competing CPU-bound process")
    ap.add_argument("--config", choices=sorted(CONFIGS), action="append",
                    help="thread configuration(s) to run (default: policy and default; one: BUNRAKU_THREADS=1)")
    ap.add_argument("--out", type=Path, default=REPO / "out" / "bench_rig_2048.json")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(child(json.loads(a.child), a.reps)))
        return 0
    sys.path.insert(0, str(REPO))
    from bunraku.threads import available_cores

    cores = available_cores()
    configs = a.config or list(DEFAULT_CONFIGS)
    print(f"bunraku rig, 2048² illustration, {cores} cores available; medians of {a.reps} runs after a warm-up")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        inputs = make_inputs(Path(tmp))
        for config in configs:
            results[config] = {"idle": measure(config, inputs, a.reps, busy=False)}
            if a.busy:
                results[config]["busy"] = measure(config, inputs, a.reps, busy=True)
            report(config, results[config]["idle"], results[config].get("busy"), cores)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(results, indent=1))
    print(f"\nwrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
