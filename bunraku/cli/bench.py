"""``bunraku bench``: Live2D-Bench over a folder of real models (``bunraku.livebench``)."""

from __future__ import annotations

import os

#: ``--stage1`` choices (``bunraku.livebench.STAGE1_CHOICES``; importing it here would
#: import SciPy for ``bunraku --help``).
STAGE1 = ("learned", "single")

DESCRIPTION = """\
Benchmark the whole pipeline on real Live2D models. Every Cubism 2 (.model.json,
index.json) and Cubism 3+ (.model3.json) model and every .bunraku bundle under
MODELS_DIR is imported, drawn at its rest pose at 512 px over white (the illustration),
rigged from that picture as `bunraku rig` rigs it (Stage 1, then Stage 2), and scored
against the artist's own rig: Stage 1 (penalised alpha IoU, order accuracy, Cov-MAE, in
the paper's 10-20 / 20-35 / 35+ layer-count bins, the one-layer answer beside it);
Stage 2 on the artist's layers (direction cosine mean / median / share >= 0.80,
magnitude ratio, area-weighted cosine, per parameter; the constant-direction and
class-mean baselines and the rigid and FFD 2x2 / 3x3 oracles beside the model; with the layers' names and
with classes from pixels); Stage 2 on the made rigs (their own keyposes against the
artist's field carried to their vertices); what a viewer sees (the artist's pixel change reproduced per
key, animated PSNR and rest PSNR / SSIM of loops against the artist's for the learned stack, the
single layer and the true layers, hole and tear fractions, the iris left visible when
the eyes shut and the mouth opening ratio). Writes REPORT_DIR/report.html
(opens from disk; pictures in REPORT_DIR/images), results.json (deterministic),
results.csv and timings.json. Each model's result is cached in REPORT_DIR/cache: a run
that is stopped resumes, and a second run redoes nothing. A model that cannot be read
is one line and a row of the report. Not measured: the diffusion decomposer, LPIPS,
the animated SSIM. Exit status 0 when at least one model was scored, 1
when none was, 2 for a bad argument (MODELS_DIR missing or holding no model)."""


def _bench(args) -> int:
    from tqdm import tqdm

    from bunraku.errors import UserError
    from bunraku.livebench import Options, run_bench

    if args.jobs is not None and args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: need at least 1")
    opts = Options(checkpoint=args.checkpoint, stage1=args.stage1, frames=args.frames)
    out = run_bench(args.models_dir, args.output, opts, jobs=args.jobs, force=args.force,
                    progress=not args.no_progress, log=tqdm.write)
    failed = len(out["failed"])
    print(f"wrote {out['report']}: {out['scored']} models scored ({out['cached']} from the cache)"
          + (f", {failed} not scored" if failed else ""))
    return 0 if out["scored"] else 1


def register(sub) -> None:
    p = sub.add_parser("bench", help="Live2D-Bench: score the whole pipeline on a folder of real models, "
                       "with an HTML report", description=DESCRIPTION)
    p.add_argument("models_dir", metavar="MODELS_DIR", help="folder of Live2D models and/or .bunraku bundles")
    p.add_argument("-o", "--output", required=True, metavar="REPORT_DIR", help="the report folder")
    p.add_argument("--checkpoint", metavar="DIR", default=None, help="Stage 2 checkpoint (default: the shipped one)")
    p.add_argument("--stage1", choices=STAGE1, default="learned",
                   help="the decomposer of the illustration: learned (default) or single (the character as one "
                        "layer); diffusion is not available here yet")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help=f"worker processes, each on one thread (default: one per core, {len(os.sched_getaffinity(0))} here)")
    p.add_argument("--frames", type=int, default=12, metavar="N", help="frames per parameter loop, 3 to 240 (default 12)")
    p.add_argument("--force", action="store_true",
                   help="replace a previous report in REPORT_DIR (its cache is kept and reused); a folder "
                        "holding anything else is refused")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_bench)
