"""Time importing everything available: every model of the npm corpus
cache and the Cubism 3+ samples, converted and written as bundles. Target: under 2
minutes on 2 cores. Prints the total, the per-model medians, and the ratio to a baseline
measured in the same run: loading every source model in its runtime without converting
(the floor any importer pays).

    .venv/bin/python benchmarks/bench_import.py [--cache DIR] [--out DIR] [--jobs 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from bunraku.corpus import find_models, load_source
from bunraku.corpus.fetch import cache_dir

REPO = Path(__file__).resolve().parents[1]


def _one(job: tuple[str, str]) -> tuple[str, float, int, float]:
    from bunraku.corpus.convert import to_rig
    from bunraku.rig.bundle import save

    model, dest = job
    t, c = time.perf_counter(), time.process_time()
    rig, rep = to_rig(load_source(model))
    save(rig, dest, overwrite=True)
    return model, time.perf_counter() - t, rep.layers, time.process_time() - c


def _load_only(model: str) -> float:
    t = time.perf_counter()
    src = load_source(model)
    src.state()
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=None)
    ap.add_argument("--samples", default=str(REPO.parent / "shared/data/live2d-samples/cubism3"))
    ap.add_argument("--out", default=None, help="bundle folder (default: a temporary one)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (the target is for 2 cores)")
    args = ap.parse_args()
    models = []
    for root in (cache_dir(args.cache), Path(args.samples)):
        if root.is_dir():
            models += [str(m) for m in find_models(root)]
    if not models:
        print("no models: run `bunraku corpus fetch` and/or provide ../shared/data")
        return 1
    with tempfile.TemporaryDirectory(prefix="bench-import-") as tmp:
        out = Path(args.out or tmp)
        jobs = [(m, str(out / f"{i:03d}.bunraku")) for i, m in enumerate(models)]
        t0 = time.perf_counter()
        base = [_load_only(m) for m in models]
        t_base = time.perf_counter() - t0
        t1 = time.perf_counter()
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            res = list(pool.map(_one, jobs))
        total = time.perf_counter() - t1
    per = [r[1] for r in res]
    print(f"models: {len(models)} ({sum(r[2] for r in res)} layers)")
    print(f"import + write, {args.jobs} workers: {total:.1f} s total (target < 120 s); "
          f"per model median {statistics.median(per):.2f} s, max {max(per):.2f} s")
    cpu = sum(r[3] for r in res)
    print(f"CPU time of the workers: {cpu:.1f} s, i.e. {cpu / args.jobs:.1f} s on {args.jobs} otherwise idle cores "
          f"(wall time above includes whatever else the machine runs)")
    print(f"baseline, load every model in its runtime (1 process): {t_base:.1f} s; "
          f"per model median {statistics.median(base):.3f} s")
    print(f"ratio import/baseline: {total / t_base:.1f}x")
    slow = sorted(res, key=lambda r: -r[1])[:3]
    print("slowest: " + ", ".join(f"{Path(r[0]).name} {r[1]:.1f} s" for r in slow))
    return 0


if __name__ == "__main__":
    sys.exit(main())
