"""``bunraku bench`` (``bunraku.livebench``, ``bunraku.bench.run``, ``bunraku.bench.report``):
the command on the built-in example and the smallest Live2D sample with a broken model
beside them, its results, its cache (a second run recomputes only what is missing and
writes the same bytes), its refusals, and its page in a real browser."""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bunraku.bench import report as REP
from bunraku.bench import run as R
from bunraku.errors import OutputExistsError, UserError
from bunraku.example import example_bundle_path
from bunraku.livebench import check_report_dir, find_inputs, foreign_report_files, model_hash

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO.parent / "shared" / "data" / "live2d-samples" / "cubism3"
SIMPLE, MARK = SAMPLES / "simple", SAMPLES / "Mark"


def bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bunraku", "bench", *args, "--no-progress"],
                          capture_output=True, text=True, cwd=REPO, timeout=600)


# --- pure parts ----------------------------------------------------------------------


def test_layer_bins_are_the_papers_and_one_below():
    assert [R.layer_bin(m) for m in (1, 9, 10, 19, 20, 34, 35, 80)] == [
        "under 10", "under 10", "10-20", "10-20", "20-35", "20-35", "35+", "35+"]


def test_worst_orders_by_metric_direction_and_skips_missing_values():
    rows = [{"name": "a", "x": 0.5}, {"name": "b", "x": 0.1}, {"name": "c", "x": None},
            {"name": "d", "x": float("nan")}, {"name": "e", "x": 0.1}]
    assert [r["name"] for r in REP.worst(rows, "x", True, 2)] == ["b", "e"]
    assert [r["name"] for r in REP.worst(rows, "x", False)] == ["a", "b", "e"]


def _doc(characters, failed=()):
    return {"options": {"stage1": "learned", "frames": 4, "checkpoint": "shipped"},
            "methods": {"stage1": ["learned", "single layer"], "made": ["learned Stage 1 + Stage 2"], "stage2": []},
            "summary": {}, "characters": characters, "failed": list(failed), "models": []}


def test_csv_has_one_row_per_model_failures_last():
    doc = _doc([{"name": "a", "path": "a.bunraku", "format": "bundle", "x": 0.25, "y": None}],
               [{"name": "b", "path": "b/b.model3.json", "status": "unreadable", "reason": "b: bad, json"}])
    rows = list(csv.DictReader(io.StringIO(REP.results_csv(doc).decode())))
    assert [(r["name"], r["status"]) for r in rows] == [("a", "ok"), ("b", "unreadable")]
    assert rows[0]["x"] == "0.25" and rows[0]["y"] == "" and rows[1]["reason"] == "b: bad, json"


def test_page_escapes_names_and_lists_what_is_not_measured():
    page = REP.render_html(_doc([{"name": "<b>x</b>", "path": "p", "format": "bundle", "gt_layers": 3}],
                                [{"name": "z", "path": "z&z", "status": "failed", "reason": "<oops>"}]),
                           {"models": {}, "run": {}}, {"<b>x</b>": {"strip": "images/x-strip.png"}}, [])
    assert "<b>x</b>" not in page and "&lt;b&gt;x&lt;/b&gt;" in page and "&lt;oops&gt;" in page
    assert 'src="images/x-strip.png"' in page and "Not measured" in page and "<script" not in page


def test_report_dir_rules(tmp_path):
    check_report_dir(tmp_path / "new", force=False)  # absent: fine
    d = tmp_path / "rep"
    (d / "cache" / "k").mkdir(parents=True)
    (d / "cache" / "k" / "result.json").write_text("{}")
    check_report_dir(d, force=False)  # only a cache: an interrupted run, resumed
    (d / "results.json").write_text("{}")
    with pytest.raises(OutputExistsError):
        check_report_dir(d, force=False)
    check_report_dir(d, force=True)
    (d / "notes.txt").write_text("mine")
    (d / "images").mkdir()
    (d / "images" / "a.png").write_bytes(b"")
    assert foreign_report_files(d) == ["notes.txt"]
    with pytest.raises(UserError, match="did not write"):
        check_report_dir(d, force=True)
    (tmp_path / "file").write_text("")
    with pytest.raises(UserError, match="not a folder"):
        check_report_dir(tmp_path / "file", force=True)


def test_inputs_and_their_hashes_leave_the_report_folder_out(tmp_path):
    root = tmp_path / "models"
    shutil.copytree(example_bundle_path(), root / "a.bunraku")
    model = '{"FileReferences": {"Moc": "m.moc3"}}'
    (root / "m.model3.json").write_text(model)
    (root / "a.bunraku" / "inside.model3.json").write_text(model)  # a bundle's own files are not models
    rep = root / "report"
    (rep / "cache" / "k").mkdir(parents=True)
    shutil.copytree(example_bundle_path(), rep / "cache" / "k" / "b.bunraku")
    (rep / "cache" / "k" / "r.model3.json").write_text(model)
    found = find_inputs(root, exclude=rep)
    assert [(f.rel, f.format, f.name) for f in found] == [("a.bunraku", "bundle", "a"),
                                                          ("m.model3.json", "cubism3", "c3-m")]
    h = model_hash(found[1], exclude=rep)
    (rep / "cache" / "k" / "result.json").write_text("{}")  # what a run adds to the report
    assert model_hash(found[1], exclude=rep) == h
    (root / "m.moc3").write_bytes(b"moc")  # a file of the model's folder
    assert model_hash(found[1], exclude=rep) != h


def test_models_dir_missing_or_empty_is_one_line_and_status_2(tmp_path):
    with pytest.raises(UserError, match="no Live2D model"):
        find_inputs(tmp_path)
    r = bench(str(tmp_path / "absent"), "-o", str(tmp_path / "rep"))
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "no such folder" in r.stderr
    assert not (tmp_path / "rep").exists()
    r = bench(str(tmp_path), "-o", str(tmp_path / "rep"))
    assert r.returncode == 2 and "no Live2D model" in r.stderr and not (tmp_path / "rep").exists()


def test_help_says_what_is_not_there():
    r = subprocess.run([sys.executable, "-m", "bunraku", "bench", "--help"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and "diffusion" in r.stdout and "{learned,single}" in r.stdout


# --- the command ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    """The example bundle, the two smallest Cubism 3 samples (when ../shared is there)
    and a model whose json is cut short."""
    root = tmp_path_factory.mktemp("models")
    shutil.copytree(example_bundle_path(), root / "example.bunraku")
    for sample in (SIMPLE, MARK):
        if sample.is_dir():
            shutil.copytree(sample, root / sample.name)
    (root / "broken").mkdir()
    (root / "broken" / "broken.model3.json").write_text('{"Version": 3, "FileRef')
    return root


@pytest.fixture(scope="module")
def first_run(models, tmp_path_factory):
    rep = tmp_path_factory.mktemp("out") / "report"
    r = bench(str(models), "-o", str(rep), "--jobs", "2", "--frames", "4")
    return rep, r


def test_the_command_scores_every_readable_model(first_run, models):
    rep, r = first_run
    assert r.returncode == 0, r.stderr
    names = ((["c3-Mark"] if (models / "Mark").is_dir() else []) + ["example"]
             + (["c3-simple"] if (models / "simple").is_dir() else []))
    doc = json.loads((rep / "results.json").read_text())
    assert [c["name"] for c in doc["characters"]] == names  # in the order of their paths
    # the unreadable model: one line naming it, a row in the report, the others scored
    lines = [l for l in r.stdout.splitlines() if "broken" in l]
    assert len(lines) == 1 and "broken/broken.model3.json: cannot be read" in lines[0]
    assert [(f["path"], f["status"]) for f in doc["failed"]] == [("broken/broken.model3.json", "unreadable")]
    text = (rep / "results.json").read_text()
    assert str(models) not in text and str(rep) not in text  # no path of this machine
    assert f"{len(names)} models scored (0 from the cache), 1 not scored" in r.stdout
    ex = next(c for c in doc["characters"] if c["name"] == "example")
    assert ex["format"] == "bundle" and ex["gt_layers"] >= 5 and ex["bin"] == "under 10"
    # Stage 1: the one-layer answer is one layer; the learned stack has many
    assert ex["stage1 single layer: n"] == 1 and ex["stage1 learned: n"] > 5
    assert ex["stage1 learned: iou_pen"] > ex["stage1 single layer: iou_pen"]
    for k in ("stage2 model: cos", "stage2 class mean: cos", "stage2 constant direction: cos",
              "stage2 oracle: FFD 3x3: cos", "stage2 model, names ignored: cos", "pixels model: score"):
        assert -1.0 <= ex[k] <= 1.0, k
    assert ex["stage2 oracle: FFD 3x3: cos"] > 0.9  # the oracle fits the artist's own field
    for m in ("learned Stage 1 + Stage 2", "single layer + Stage 2", "true layers + Stage 2", "still image"):
        assert 10.0 < ex[f"loops {m}: anim_psnr"] < 60.0, m
    for m in ("learned Stage 1 + Stage 2", "true layers + Stage 2"):
        assert 0.0 <= ex[f"holes {m}: hole"] <= 1.0 and 0.0 <= ex[f"holes {m}: tear"] <= 1.0
    # blink and mouth: the hand-made irises hide under the lids but for a sliver, and the
    # flat rig's rebuilt eyes shut
    assert ex["closure artist: iris_shut"] < 0.25
    assert ex["closure learned Stage 1 + Stage 2: iris_shut"] <= 0.05
    assert ex["closure learned Stage 1 + Stage 2: mouth_ratio"] > 0.0
    # Stage 2 on the made rigs: the true layers' rig points the artist's way
    for m in ("learned Stage 1 + Stage 2", "single layer + Stage 2", "true layers + Stage 2"):
        assert -1.0 <= ex[f"made {m}: cos"] <= 1.0, m
    assert ex["made true layers + Stage 2: cos"] > 0.5
    s = doc["summary"]
    assert s["closure"]["artist"]["eyes"] >= 2
    assert set(s["made"]) == {"learned Stage 1 + Stage 2", "single layer + Stage 2", "true layers + Stage 2"}
    assert s["characters"] == len(names)
    assert set(s["stage1"]["all"]) == {"learned", "single layer"} and "under 10" in s["stage1"]["bins"]
    assert s["stage2"]["model"]["characters"] == len(names) and s["stage2"]["model"]["per_param"]
    model = next(m for m in doc["models"] if m["name"] == "example")
    assert model["loops"]["params"][0] == "ParamAngleX" and model["loops"]["frames"] == 4
    assert "timings" not in model  # timings are not results: timings.json
    t = json.loads((rep / "timings.json").read_text())
    assert t["run"]["computed"] == len(names) + 1 and set(t["models"]) == set(names)  # + the broken one
    assert all(v["phases"]["stage 1"] > 0 for v in t["models"].values())
    # the CSV: a row per model, the failure last
    rows = list(csv.DictReader(io.StringIO((rep / "results.csv").read_text())))
    assert [r["status"] for r in rows] == ["ok"] * len(names) + ["unreadable"]
    assert float(rows[0]["stage2 model: cos"]) == pytest.approx(doc["characters"][0]["stage2 model: cos"])
    # pictures: in images/, named by the page, nothing else in the folder
    for n in names:
        for kind, ext in (("strip", "png"), ("sheet", "png"), ("loop", "gif")):
            assert (rep / "images" / f"{n}-{kind}.{ext}").stat().st_size > 1000
    assert foreign_report_files(rep) == []


def test_a_second_run_hits_the_cache_and_writes_the_same_bytes(first_run, models):
    rep, _ = first_run
    before = (rep / "results.json").read_bytes()
    r = bench(str(models), "-o", str(rep), "--frames", "4")
    assert r.returncode == 2 and "already exists" in r.stderr and "--force" in r.stderr
    entries = sorted((rep / "cache").iterdir())
    assert len(entries) == len(json.loads(before)["characters"])
    # one model's entry lost (a run stopped before it): only that one is recomputed, by
    # one worker this time, and results.json comes out byte for byte the same
    example = next(e for e in entries if json.loads((e / "result.json").read_text())["name"] == "example")
    shutil.rmtree(example)
    r = bench(str(models), "-o", str(rep), "--frames", "4", "--force", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    cached = len(entries) - 1
    assert f"({cached} from the cache)" in r.stdout
    t = json.loads((rep / "timings.json").read_text())
    assert t["run"] == {"models": len(entries) + 1, "cached": cached, "computed": 2, "workers": 1}  # example, broken
    assert t["models"]["example"]["cached"] is False
    assert all(v["cached"] for n, v in t["models"].items() if n != "example")
    assert (rep / "results.json").read_bytes() == before
    assert sorted(p.name for p in (rep / "cache").iterdir()) == [e.name for e in entries]  # the same key again


@pytest.mark.browser
def test_the_page_renders_in_a_browser_with_its_images(first_run):
    from bunraku.viewer.browser import CHROMIUM, launch

    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is absent: `make bootstrap-test` installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    rep, _ = first_run
    errors: list[str] = []
    with sync_playwright() as p:
        ctx = launch(p, rep.parent / "chromium-profile", viewport={"width": 1200, "height": 900})
        try:
            page = ctx.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("requestfailed", lambda q: errors.append(f"failed: {q.url}"))
            page.goto((rep / "report.html").as_uri())
            assert "Live2D-Bench" in page.title()
            assert page.locator("h2#summary").count() == 1 and page.locator("table").count() >= 8
            # open every character and load every picture (they are lazy)
            page.evaluate("document.querySelectorAll('details').forEach(d => d.open = true);"
                          "document.querySelectorAll('img').forEach(i => i.loading = 'eager')")
            page.wait_for_function("[...document.images].every(i => i.complete)", timeout=30000)
            sizes = page.evaluate("[...document.images].map(i => [i.getAttribute('src'), i.naturalWidth])")
        finally:
            ctx.close()
    assert sizes and all(w > 0 for _, w in sizes), sizes
    assert {s for s, _ in sizes} >= {"images/example-strip.png", "images/example-sheet.png", "images/example-loop.gif"}
    assert errors == []
