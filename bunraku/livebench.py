"""``bunraku bench``: Live2D-Bench over a folder of real models, as library calls.

    summary = run_bench("models/", "report/", Options(stage1="learned"), jobs=2)

Every Cubism 2 / 3+ model json (``bunraku.corpus.find_models``) and every ``.bunraku``
bundle under the models folder is, one model at a time (``bench_model``):

1. imported (``bunraku.corpus``; a bundle is read as it is): the *artist's rig*;
2. drawn at its rest pose at ``SIZE`` px over white: the *illustration*;
3. decomposed by Stage 1 (``--stage1``: the learned decomposer, or the single layer; the
   single-layer answer is always scored beside the learned one) and compared with the
   ground-truth stack (``bunraku.train.stage1.corpus.gt_stack``: the drawables merged by
   part at rest);
4. rigged as ``bunraku rig`` rigs a flat image (``pipeline.rig_from_stack`` then
   ``pipeline.animate``: labels, the checkpoint's keyposes, the blink, hair sway, the
   structural keyposes), from the Stage 1 stack, from the single layer and from the true
   layers;
5. scored (``bunraku.bench.run``): Stage 1 metrics, Stage 2 on the artist's layers and
   meshes (the model beside the constant-direction and class-mean baselines built from
   the checkpoint's own motion prior, and the rigid and FFD 2 x 2 / 3 x 3 oracles; the model also with the
   layers' names ignored, classes from pixels), the artist's pixel change reproduced per
   key, loops against the artist's, holes, blink closure and mouth opening.

Each model's result and pictures are cached under ``REPORT_DIR/cache/KEY`` (KEY: the
hash of the model's files, the Stage 1 / Stage 2 / recogniser weights, the options and
``CACHE_VERSION``), so an interrupted run resumes and a second run redoes nothing. The
report (``bunraku.bench.report``) is written at the end. Results are deterministic:
the models are scored in spawned worker processes whose numerical libraries all run on
one thread (``WORKER_ENV``), whatever ``--jobs`` and the calling process are, and
``results.json`` holds no timings (those go to ``timings.json``) and no absolute paths.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import time
from pathlib import Path

from bunraku import threads
from bunraku.bench.report import IMAGES, REPORT_FILES
from bunraku.errors import OutputExistsError, UserError
from bunraku.fsio import atomic_dir

#: Bumped whenever what a cached result holds, or how it is computed, changes.
CACHE_VERSION = 4
#: Stage 1 choices (``--stage1``); the diffusion decomposer is another issue's.
STAGE1_CHOICES = ("learned", "single")
#: Longest side (px) of the rig canvas a model is imported at (the illustration is drawn
#: at ``bunraku.bench.run.SIZE`` from it).
IMPORT_SIZE = 1024
#: The cache folder inside a report folder (which also holds
#: ``bunraku.bench.report.REPORT_FILES`` and ``IMAGES``).
CACHE = "cache"
RESULT = "result.json"
SINGLE = "single layer"
TRUE = "true layers + Stage 2"


@dataclasses.dataclass(frozen=True)
class Options:
    """``checkpoint``: the Stage 2 checkpoint folder (None: the shipped one); ``stage1``:
    one of ``STAGE1_CHOICES``; ``frames``: frames per parameter loop."""

    checkpoint: str | None = None
    stage1: str = "learned"
    frames: int = 12

    def made_methods(self) -> list[str]:
        """The made rigs' method names, the one ``bunraku rig`` makes first."""
        return list(dict.fromkeys([main_method(self.stage1), f"{SINGLE} + Stage 2", TRUE]))


def stage1_name(stage1: str) -> str:
    """The Stage 1 method's name in the results (the ``--stage1`` choice)."""
    return SINGLE if stage1 == "single" else stage1


def main_method(stage1: str) -> str:
    return f"{SINGLE} + Stage 2" if stage1 == "single" else f"{stage1} Stage 1 + Stage 2"


@dataclasses.dataclass
class ModelInput:
    """One model found under the models folder. ``path``: its json or bundle folder;
    ``rel``: that path relative to the models folder (POSIX); ``name``: unique and file
    name safe; ``format``: cubism2, cubism3 or bundle."""

    path: Path
    rel: str
    name: str
    format: str


def _is_bundle(p: Path) -> bool:
    return p.is_dir() and (p / "rig.json").is_file()


def find_inputs(models_dir: Path | str, exclude: Path | str | None = None) -> list[ModelInput]:
    """Every model json and bundle under ``models_dir`` (sorted by relative path), none
    inside ``exclude`` (the report folder) or inside a bundle. UserError when the folder
    is missing or holds none."""
    from bunraku.corpus import bundle_names, find_models, model_format

    root = Path(models_dir)
    if not root.is_dir():
        raise UserError(f"{root}: no such folder" if not root.exists() else f"{root}: not a folder")
    skip = Path(exclude).resolve() if exclude is not None else None

    def inside(p: Path, q: Path | None) -> bool:
        if q is None:
            return False
        p, q = p.resolve(), q.resolve()
        return p == q or q in p.parents

    bundles = sorted(p for p in [root, *root.rglob("*")] if _is_bundle(p) and not inside(p, skip))
    bundles = [b for b in bundles if not any(inside(b, o) for o in bundles if o != b)]
    models = [m for m in find_models(root) if not inside(m, skip)
              and not any(inside(m, b) for b in bundles)]
    names = bundle_names(models, [model_format(m) for m in models])
    found = [ModelInput(m, m.relative_to(root).as_posix(), n, model_format(m)) for m, n in zip(models, names)]
    found += [ModelInput(b, b.relative_to(root).as_posix() if b != root else ".",
                         _safe(b.resolve().name.removesuffix(".bunraku")), "bundle") for b in bundles]
    seen: dict[str, int] = {}
    for f in found:  # names unique across models and bundles
        k = seen.get(f.name, 0)
        seen[f.name] = k + 1
        if k:
            f.name = f"{f.name}-{k + 1}"
    found.sort(key=lambda f: f.rel)
    if not found:
        raise UserError(f"{root}: no Live2D model (*.model3.json, *.model.json, index.json) or .bunraku bundle under it")
    return found


def _safe(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "model"


def _tree_hash(folder: Path, h, exclude: Path | None = None) -> None:
    skip = exclude.resolve() if exclude is not None else None
    for p in sorted(folder.rglob("*")):
        if skip is not None and (p.resolve() == skip or skip in p.resolve().parents):
            continue  # the report folder inside a model's folder: its cache changes every run
        if p.is_file() and not p.is_symlink():
            h.update(p.relative_to(folder).as_posix().encode() + b"\0")
            with p.open("rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            h.update(b"\0")


def model_hash(m: ModelInput, memo: dict | None = None, exclude: Path | None = None) -> str:
    """sha256 of every file of the model: a bundle's folder; a model json with every file
    under its folder (the moc, textures, physics it names live there), none inside
    ``exclude`` (the report folder)."""
    folder = m.path if m.format == "bundle" else m.path.parent
    memo = {} if memo is None else memo
    if folder not in memo:
        h = hashlib.sha256()
        _tree_hash(folder, h, exclude)
        memo[folder] = h.hexdigest()
    return hashlib.sha256(f"{memo[folder]}:{m.path.name}".encode()).hexdigest()


def weights_hash(opts: Options) -> str:
    """sha256 of the Stage 2 checkpoint's files and the shipped Stage 1 and recogniser
    weights (what the results depend on besides the model and the code)."""
    from bunraku.animate.checkpoint import DEFAULT_DIR

    ckpt = Path(opts.checkpoint) if opts.checkpoint else DEFAULT_DIR
    if not ckpt.is_dir():
        raise UserError(f"{ckpt}: not a Stage 2 checkpoint folder")
    pkg = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for folder in (ckpt, pkg / "decompose" / "learned" / "weights", pkg / "recognize" / "weights"):
        _tree_hash(folder, h)
    return h.hexdigest()


def cache_key(model_digest: str, weights_digest: str, opts: Options) -> str:
    from bunraku import __version__

    doc = {"cache": CACHE_VERSION, "bunraku": __version__, "model": model_digest, "weights": weights_digest,
           "stage1": opts.stage1, "frames": opts.frames}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]


# --- one model -----------------------------------------------------------------------

_RESOURCES: dict = {}


def _resources(opts: Options) -> dict:
    """The process's checkpoint, decomposers and appearance encoder, loaded once."""
    key = (opts.checkpoint, opts.stage1)
    if key not in _RESOURCES:
        from bunraku.animate.appearance import FeatureCache, get_encoder
        from bunraku.animate.checkpoint import load as load_ckpt
        from bunraku.decompose.flat import make_decomposer

        ckpt = load_ckpt(opts.checkpoint)
        decomposers = {SINGLE: make_decomposer("single")}
        if opts.stage1 == "learned":
            decomposers = {"learned": make_decomposer("learned"), **decomposers}
        _RESOURCES.clear()
        _RESOURCES[key] = {"ckpt": ckpt, "decomposers": decomposers,
                           "features": FeatureCache(get_encoder(ckpt.encoder))}
    return _RESOURCES[key]


@contextlib.contextmanager
def _one_thread():
    """torch on one thread (the results must not depend on the worker count)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def read_artist(m: ModelInput, max_size: int = IMPORT_SIZE):
    """The artist's rig of a model input (UserError for a model that cannot be read)."""
    if m.format == "bundle":
        from bunraku.rig.bundle import load

        return load(m.path)
    from bunraku.corpus import load_source
    from bunraku.corpus.convert import to_rig

    rig, _ = to_rig(load_source(m.path), max_size=max_size, name=m.name)
    return rig


def _predictors(ckpt) -> dict:
    """Stage 2 on the artist's layers: the model, the baselines its motion prior gives
    (none for a checkpoint without one) and three oracles (rigid translation per layer,
    FFD 2 x 2 and 3 x 3 lattices), all on its vocabulary."""
    from bunraku.bench.stage2 import ModelPredictor
    from bunraku.train import baselines as B

    out = {"model": ModelPredictor(ckpt.model, ckpt.vocab)}
    prior = getattr(ckpt.model, "prior", None)
    for cls, name in ((B.ConstantDirection, "constant direction"), (B.ClassMean, "class mean")):
        if prior is not None:
            b = cls()
            b.prior = prior
            b.vocab = list(ckpt.vocab)
            out[name] = b
    # the oracles read the artist's own field: ceilings of what a field of that form can
    # reproduce, not methods (the pixel score's targets are stated against the rigid one)
    for name, oracle in (("oracle: rigid per layer", B.TranslationOracle()), ("oracle: FFD 2x2", B.FFDOracle(2)),
                         ("oracle: FFD 3x3", B.FFDOracle(3))):
        oracle.vocab = list(ckpt.vocab)
        out[name] = oracle
    return out


def bench_model(m: ModelInput, opts: Options, dest: Path) -> dict:
    """Run one model through the whole pipeline and score it; its pictures are written
    into ``dest`` (``strip.png``, ``sheet.png``, ``loop.gif``). Returns the JSON-ready
    result (with ``timings``, seconds per phase)."""
    import numpy as np

    from bunraku.animate.data import character_from_rig
    from bunraku.bench import run as R
    from bunraku.bench.stage2 import ModelPredictor
    from bunraku.decompose.flat import decompose_image
    from bunraku.pipeline import PREVIEW_PARAMS, Prepared, animate, rig_from_stack
    from bunraku.recognize import label_rig
    from bunraku.render import render
    from bunraku.render.video import write_animation, write_png
    from bunraku.train.stage1.corpus import gt_stack

    res = _resources(opts)
    ckpt = res["ckpt"]
    timings: dict[str, float] = {}
    clock = [time.perf_counter()]

    def lap(phase: str) -> None:
        now = time.perf_counter()
        timings[phase] = round(now - clock[0], 3)
        clock[0] = now

    artist = read_artist(m)
    rest = artist.rest_values()
    lap("import")
    image = render(artist, rest, R.SIZE, R.WHITE)
    gt = gt_stack(artist, rest, R.SIZE)
    lap("illustration and ground truth")
    stacks = {name: decompose_image(image, d) for name, d in res["decomposers"].items()}
    stage1 = R.score_stacks(stacks, gt)
    main_stack = stacks[stage1_name(opts.stage1)]
    write_png(R.stack_strip([("ground truth", gt), (stage1_name(opts.stage1), R.character_layers(main_stack))]),
              dest / "strip.png")
    lap("stage 1")
    sources = {main_method(opts.stage1): main_stack,
               f"{SINGLE} + Stage 2": stacks[SINGLE], TRUE: gt}
    made, character_only, notes = {}, {}, []
    for name, st in sources.items():
        base, static, stack_notes = rig_from_stack(st)
        prepared = Prepared(base, static, list(stack_notes), stage1=st.decomposed)
        made[name] = animate(prepared, opts.checkpoint)
        notes += [f"{name}: {n}" for n in prepared.notes]
        # holes are counted on the character: the opaque background layer the gate
        # separates would cover every one
        character_only[name] = dataclasses.replace(made[name], layers=[
            dataclasses.replace(l, opacity=0.0) if l.id in static else l for l in made[name].layers])
    lap("stage 2 (bunraku rig)")

    params = R.loop_params(artist, list(made.values()), PREVIEW_PARAMS)
    loops, truth, shown = R.score_loops(artist, made, image, params, opts.frames)
    images = {"strip": "strip.png", "sheet": None, "loop": None}
    if truth:
        write_animation(R.loop_pair(truth, shown[main_method(opts.stage1)]), dest / "loop.gif", fps=12.0)
        images["loop"] = "loop.gif"
    lap("loops")
    holes = R.score_holes(character_only, artist)
    lap("holes")
    closure = R.score_closure(character_only, artist)
    lap("blink and mouth")
    made_triples = R.score_made(made, artist, m.name, list(ckpt.vocab))
    lap("stage 2 on the made rigs")

    character = character_from_rig(artist, m.name, res["features"].features([l.texture for l in artist.layers]))
    predictors = _predictors(ckpt)
    triples = R.score_stage2(character, predictors)
    relabelled, _ = label_rig(artist, "pixels")
    stripped = dataclasses.replace(character, cls=[l.cls for l in relabelled.layers])
    triples.update(R.score_stage2(stripped, {"model, names ignored": ModelPredictor(ckpt.model, ckpt.vocab)}))
    lap("stage 2 on artist layers")
    keys, sheet = R.score_pixels(character, artist, predictors, "model")
    if sheet is not None:
        write_png(sheet, dest / "sheet.png")
        images["sheet"] = "sheet.png"
    lap("pixels")
    data_params = sorted({r.param for r in character.records})
    return {
        "name": m.name, "path": m.rel, "format": m.format,
        "artist": {"layers": len(artist.layers), "canvas": [artist.canvas.width, artist.canvas.height],
                   "parameters": data_params,
                   "unmapped_parameters": [p for p in data_params if p not in ckpt.vocab]},
        "stage1": {"m": len(gt.layers), "bin": R.layer_bin(len(gt.layers)), "methods": stage1},
        "stage2": {"triples": triples},
        "made": made_triples,
        "pixels": {"keys": keys},
        "loops": {"params": params, "frames": opts.frames, "methods": loops,
                  "layers": {n: len(r.layers) for n, r in made.items()}},
        "holes": holes,
        "closure": closure,
        "notes": notes,
        "images": images,
        "illustration": [int(image.shape[1]), int(image.shape[0])],
        "timings": timings,
        "seconds": round(float(np.sum(list(timings.values()))), 3),
    }


def _clean(x):
    """JSON-ready: non-finite floats become None, floats are rounded to 8 significant digits,
    tuples become lists, NumPy scalars become Python numbers."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return float(f"{v:.8g}") if v == v and abs(v) != float("inf") else None
    return x


def _bench_one(job: tuple) -> tuple:
    """A worker's job: (index, model, options, cache entry path) -> (index, "ok", result)
    or (index, "failed", one-line reason). The result and pictures land in the cache
    entry, written atomically."""
    i, m, opts, entry = job
    try:
        with _one_thread(), atomic_dir(entry, overwrite=True, kind="cache") as tmp:
            result = _clean(bench_model(m, opts, tmp))
            (tmp / RESULT).write_text(json.dumps(result, indent=1) + "\n")
        return i, "ok", result
    except UserError as e:
        return i, "unreadable", (str(e).splitlines() or [type(e).__name__])[0]
    except Exception as e:  # a model the pipeline fails on must not stop the others
        return i, "failed", f"{type(e).__name__}: {(str(e).splitlines() or [''])[0]}"


#: The environment of a worker process: every numerical library on one thread (they
#: read it when they load, so it is set before the workers are started).
WORKER_ENV = {**{var: "1" for var in threads.COUNT_VARS}, **threads.WAIT_VARS}


@contextlib.contextmanager
def _environment(values: dict[str, str]):
    """``values`` in ``os.environ`` for the block (the processes it starts inherit them)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


# --- the report folder ---------------------------------------------------------------


def foreign_report_files(folder: Path) -> list[str]:
    """Files under ``folder`` (relative POSIX paths) that a report of this tool does not
    hold: anything but ``REPORT_FILES``, ``images/*`` and ``cache/*/*``; links count."""
    out = []
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        top = rel.parts[0]
        if p.is_symlink():
            out.append(rel.as_posix())
        elif p.is_dir():
            if len(rel.parts) == 1 and top not in (IMAGES, CACHE) and not top.startswith("."):
                out.append(rel.as_posix() + "/")
        elif len(rel.parts) == 1:
            if top not in REPORT_FILES and not top.startswith("."):
                out.append(top)
        elif top not in (IMAGES, CACHE):
            out.append(rel.as_posix())
    return [f for f in out if not any(f.startswith(g) and g.endswith("/") and f != g for g in out)]


def check_report_dir(report_dir: Path, force: bool) -> None:
    """Refuse (before any work) a report folder that is a file, holds files this tool
    did not write, or holds a finished report without ``force``. A folder with only a
    cache (an interrupted run) is resumed without ``force``."""
    if not os.path.lexists(report_dir):
        return
    if report_dir.is_symlink() or not report_dir.is_dir():
        raise UserError(f"{report_dir}: exists and is not a folder")
    foreign = foreign_report_files(report_dir)
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise UserError(f"{report_dir}: holds files this tool did not write ({foreign[0]}{more}); "
                        f"--force replaces only a previous bench report: empty the folder or choose another")
    finished = [n for n in (*REPORT_FILES, IMAGES) if os.path.lexists(report_dir / n)]
    if finished and not force:
        raise OutputExistsError(report_dir)


def _relative(reason: str, m: ModelInput, models_dir) -> str:
    """A failure's reason with the model's paths relative to the models folder (no path
    of this machine in results.json)."""
    root = str(Path(models_dir))
    for full in (str(m.path), str(m.path.resolve())):
        reason = reason.replace(full, m.rel)
    for r in (root, str(Path(root).resolve())):
        reason = reason.replace(r.rstrip("/") + "/", "")
    return reason


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def run_bench(models_dir: Path | str, report_dir: Path | str, opts: Options | None = None, jobs: int | None = None,
              force: bool = False, progress: bool = True, log=print) -> dict:
    """Benchmark every model under ``models_dir`` and write the report into
    ``report_dir`` (see the module docstring). ``jobs``: worker processes (default one per
    core; spawned, so a script calling this runs it under ``if __name__ == "__main__"``);
    ``log``: called with one line per model that could not be scored. Returns {"scored",
    "failed", "cached", "report", "summary"}."""
    from bunraku.bench import report as REP
    from bunraku.bench.run import gallery_metrics, per_character, summarise_results

    opts = opts or Options()
    if opts.stage1 not in STAGE1_CHOICES:
        raise UserError(f"--stage1 {opts.stage1}: one of {', '.join(STAGE1_CHOICES)}")
    if not 3 <= opts.frames <= 240:  # two frames would both be at rest: nothing animated to score
        raise UserError(f"--frames {opts.frames}: need 3 to 240")
    report_dir = Path(report_dir)
    inputs = find_inputs(models_dir, exclude=report_dir)
    check_report_dir(report_dir, force)
    if opts.checkpoint is not None:
        from bunraku.animate.checkpoint import load as load_ckpt

        load_ckpt(opts.checkpoint)  # a bad checkpoint costs a line, not a run
    weights = weights_hash(opts)
    memo: dict = {}
    keys = [cache_key(model_hash(m, memo, report_dir), weights, opts) for m in inputs]
    cache = report_dir / CACHE
    cache.mkdir(parents=True, exist_ok=True)

    outcomes: list = [None] * len(inputs)
    cached = 0
    for i, k in enumerate(keys):
        f = cache / k / RESULT
        if f.is_file():
            try:
                result = json.loads(f.read_text())
            except ValueError:
                continue  # a damaged entry is redone
            # the same files elsewhere (moved, renamed, copied): the result is theirs, the name this run's
            result.update(name=inputs[i].name, path=inputs[i].rel, format=inputs[i].format)
            outcomes[i] = ("ok", result)
            cached += 1
    todo = [(i, inputs[i], opts, cache / keys[i]) for i in range(len(inputs)) if outcomes[i] is None]
    workers = max(1, min(jobs or len(os.sched_getaffinity(0)), len(todo)))

    from tqdm import tqdm

    bar = tqdm(total=len(inputs), initial=cached, desc="bench", unit="model", disable=not progress)

    def done(out: tuple) -> None:
        i, status, payload = out
        outcomes[i] = (status, payload)
        bar.update(1)
        if status != "ok":
            log(f"{inputs[i].rel}: {'cannot be read' if status == 'unreadable' else 'failed'}: {payload}")

    try:
        if todo:
            # Always in worker processes, one job or many: a worker's libraries load under
            # WORKER_ENV, whatever thread policy this process runs under, so the results
            # do not depend on --jobs or on the caller (NumPy's BLAS reads its thread
            # count once, when it loads).
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with _environment(WORKER_ENV), ProcessPoolExecutor(
                    workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker) as pool:
                for future in as_completed([pool.submit(_bench_one, job) for job in todo]):
                    done(future.result())
    finally:
        bar.close()

    results = [o[1] for o in outcomes if o[0] == "ok"]
    failed = [{"path": m.rel, "name": m.name, "status": o[0], "reason": _relative(o[1], m, models_dir)}
              for m, o in zip(inputs, outcomes) if o[0] != "ok"]
    rows = [per_character(r) for r in results]
    summary = summarise_results(results) if results else {}
    doc = _clean({
        "tool": "bunraku bench", "cache_version": CACHE_VERSION,
        "options": {"stage1": opts.stage1, "frames": opts.frames,
                    "checkpoint": "shipped" if opts.checkpoint is None else Path(opts.checkpoint).name,
                    "weights_sha256": weights},
        "methods": {"stage1": list(dict.fromkeys([stage1_name(opts.stage1), SINGLE])), "made": opts.made_methods(),
                    "stage2": list(dict.fromkeys(m for r in results for m in r["stage2"]["triples"]))},
        "summary": summary,
        "characters": rows,
        "failed": failed,
        "models": [{k: v for k, v in r.items() if k not in ("timings", "seconds")} for r in results],
    })
    computed = {i for i, *_ in todo}
    timing_doc = {"models": {o[1]["name"]: {"path": o[1]["path"], "phases": o[1]["timings"],
                                            "seconds": o[1]["seconds"], "cached": i not in computed}
                             for i, o in enumerate(outcomes) if o[0] == "ok"},
                  "run": {"models": len(inputs), "cached": cached, "computed": len(todo), "workers": workers}}
    images = {r["name"]: {kind: cache / k / f for kind, f in r["images"].items() if f}
              for r, k in ((o[1], k) for o, k in zip(outcomes, keys) if o[0] == "ok")}
    gallery = gallery_metrics(stage1_name(opts.stage1), "model", main_method(opts.stage1))
    REP.write_report(report_dir, doc, timing_doc, images, gallery, force=force, link=_link_or_copy)
    return {"scored": len(results), "failed": failed, "cached": cached, "report": report_dir / "report.html",
            "summary": summary}
