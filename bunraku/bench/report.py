"""The ``bunraku bench`` report: ``report.html``, ``results.json``, ``results.csv`` and
``timings.json`` from the results document, and the pictures in a sibling ``images/``
folder the page names relatively (the page opens from disk, needs no network and runs no
script).

``results_json``, ``results_csv`` and ``render_html`` are pure functions of the results
document (``bunraku.livebench.run_bench`` builds it: ``options``, ``methods``,
``summary``, ``characters`` (one flat row each, ``bunraku.bench.run.per_character``),
``failed`` and ``models``); ``write_report`` writes the folder's outputs, each
atomically (``bunraku.fsio``), the page last.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
from collections.abc import Callable
from pathlib import Path

from bunraku.fsio import atomic_dir, write_file
from bunraku.rig.parameters import VOCAB_8

#: The report folder's files besides ``IMAGES`` and the cache.
REPORT_FILES = ("report.html", "results.json", "results.csv", "timings.json")
IMAGES = "images"
#: Which picture the failure gallery shows for a metric's section (by the column's prefix).
GALLERY_PICTURE = {"stage1": "strip", "stage2": "sheet", "pixels": "sheet", "loops": "loop", "holes": "loop", "closure": "loop", "made": "loop"}
#: What the report does not measure (said on the page, in ``--help`` and docs/bench.md).
NOT_MEASURED = (
    "Stage 1 by the diffusion decomposer (--stage1 diffusion is another issue's)",
    "LPIPS (no offline AlexNet trunk, docs/stack.md)",
    "the animated SSIM of the loops (85 ms a frame: it would double the cost; "
    "benchmarks/bench_stage1_loop.py reports it)",
)


def results_json(doc: dict) -> bytes:
    """The results document as JSON bytes (deterministic: insertion order, no timings)."""
    return (json.dumps(doc, indent=1, ensure_ascii=False, allow_nan=False) + "\n").encode("utf-8")


def results_csv(doc: dict) -> bytes:
    """One row per model: the scored characters' rows (``doc["characters"]``, status
    ``ok``), then the models that could not be scored (status and reason)."""
    rows = [{"status": "ok", **r} for r in doc.get("characters", [])]
    rows += [{"name": f["name"], "path": f["path"], "status": f["status"], "reason": f["reason"]}
             for f in doc.get("failed", [])]
    cols = list(dict.fromkeys(["name", "path", "format", "status", *(k for r in rows for k in r), "reason"]))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    return buf.getvalue().encode("utf-8")


def _num(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)
    return f"{v:.{digits}f}"


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _table(head: list[str], rows: list[list], cls: str = "") -> str:
    out = [f'<table class="{cls}">' if cls else "<table>", "<thead><tr>"]
    out += [f"<th>{_e(h)}</th>" for h in head]
    out.append("</tr></thead><tbody>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _anchor(name: str) -> str:
    return "char-" + "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def _img(src: str | None, alt: str, cls: str = "") -> str:
    if not src:
        return '<span class="none">(no picture)</span>'
    return f'<img src="{_e(src)}" alt="{_e(alt)}" loading="lazy"{f" class={chr(34)}{cls}{chr(34)}" if cls else ""}>'


CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:1.5em auto;max-width:1280px;padding:0 1em;color:#222}
h1{font-size:1.6em}h2{margin-top:2em;border-bottom:1px solid #ccc}h3{margin-top:1.4em}
table{border-collapse:collapse;margin:.6em 0}th,td{border:1px solid #ddd;padding:3px 7px;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}
.gallery{display:flex;flex-wrap:wrap;gap:8px}.gallery figure{margin:0;width:250px}
.gallery img{max-width:250px;max-height:190px;border:1px solid #ddd}
figcaption{font-size:12px}details{margin:.4em 0;border:1px solid #eee;padding:.3em .6em}
summary{cursor:pointer;font-weight:600}.pics img{max-width:100%;border:1px solid #ddd;margin:.3em 0}
.groups{display:flex;flex-wrap:wrap;gap:0 14px;align-items:flex-start}
.none{color:#888;font-style:italic}.note{color:#555}code{background:#f4f4f4;padding:0 3px}
"""


def _summary_table(doc: dict) -> str:
    s = doc.get("summary") or {}
    m = doc["methods"]
    rows = []
    s1 = s.get("stage1", {}).get("all", {})
    for f, title in (("iou_pen", "Stage 1 penalised α-IoU"), ("order_match", "Stage 1 order accuracy"),
                     ("cov_mae", "Stage 1 Cov-MAE (lower is better)")):
        rows.append([_e(title)] + [_num(s1.get(k, {}).get(f)) for k in m["stage1"]])
    head_s1 = ["metric", *m["stage1"]]
    s2 = s.get("stage2", {})
    rows2 = []
    for k in m["stage2"]:
        v = s2.get(k)
        if v:
            share = v["usable"] / v["characters"] if v["characters"] else None
            rows2.append([_e(k), _num(v["cos_mean"]), _num(v["cos_median"]), _num(share), _num(v["mag_median"]),
                          _num(v["cos_area_mean"])])
    px = s.get("pixels", {})
    rows3 = [[_e(k), _num(v["score_mean"]), _num(v["score_median"]), _num(v["key_psnr"], 2)]
             for k, v in px.items()]
    loops, holes, made, closure = s.get("loops", {}), s.get("holes", {}), s.get("made", {}), s.get("closure", {})
    rows4 = [[_e(k), _num(v.get("anim_psnr_median"), 2), _num(v.get("rest_psnr_median"), 2), _num(holes.get(k, {}).get("hole_mean"), 4),
              _num(holes.get(k, {}).get("tear_mean"), 4), _num(made.get(k, {}).get("cos_mean")),
              _num(closure.get(k, {}).get("iris_shut_median")), _num(closure.get(k, {}).get("mouth_ratio_median"))]
             for k, v in loops.items()]
    return (_table(head_s1, rows)
            + _table(["Stage 2 on artist layers", "cosine mean", "median", "share ≥ 0.80", "magnitude ratio (median)",
                      "area-weighted cosine"], rows2)
            + _table(["artist's pixel change reproduced", "mean", "median", "key PSNR dB"], rows3)
            + _table(["made rig against the artist's", "animated PSNR dB (median)", "rest PSNR dB (median)",
                      "hole fraction (mean)", "tear fraction (mean)", "Stage 2 cosine (mean)",
                      "iris left visible when shut (median)", "mouth opening ratio (median)"], rows4))


def _stage1_section(doc: dict) -> str:
    s1 = (doc.get("summary") or {}).get("stage1", {})
    fields = ("iou_pen", "order_match", "order_pen", "cov_mae", "cov_over", "cov_under", "rgb_l1_pen", "psnr", "ssim")
    out = ["<h2 id=stage1>Stage 1</h2><p class=note>Against the ground truth: the artist's drawables merged by "
           "part at rest (one layer per draw-order run). The background layer the gate separates is left out. "
           "Bins by ground-truth layer count: the paper's 10–20 / 20–35 / 35+, and below 10.</p>"]
    groups = [("all characters", s1.get("all", {}))] + [(f"{b} layers", v) for b, v in s1.get("bins", {}).items()]
    rows = []
    for g, per in groups:
        for method, a in per.items():
            rows.append([_e(g), _e(method), _num(a["cases"])] + [_num(a.get(f)) for f in fields])
    out.append(_table(["characters", "method", "cases", *fields], rows))
    return "".join(out)


def _stage2_section(doc: dict) -> str:
    s2 = (doc.get("summary") or {}).get("stage2", {})
    out = ["<h2 id=stage2>Stage 2 on the artist's layers</h2><p class=note>The artist's layers and meshes "
           "through the checkpoint; direction cosine on the vertices the artist moves, per (layer, parameter, "
           "key), then per character (bunraku.bench.stage2). Baselines from the checkpoint's own motion prior; "
           "the oracles (rigid translation per layer, FFD 2×2 and 3×3 lattices) fit the artist's own field (expressiveness ceilings, not methods). "
           "“names ignored”: the layers' classes from their pixels, not their names.</p>"]
    rows = [[_e(k), _num(v["characters"]), _num(v["cos_mean"]), _num(v["cos_median"]),
             f'{v["usable"]}/{v["characters"]}', _num(v["mag_median"]), _num(v["cos_area_mean"]),
             _num(v["cos_area_median"])] for k, v in s2.items()]
    out.append(_table(["method", "characters", "cosine mean", "median", "≥ 0.80", "magnitude ratio",
                       "area-cos mean", "area-cos median"], rows))
    made = (doc.get("summary") or {}).get("made", {})
    if made:
        out.append("<h3>On the made rigs</h3><p class=note>Each made rig's own keyposes (what bunraku rig "
                   "wrote) against the artist's field carried to its vertices: every vertex takes the "
                   "displacement of the artist's drawable under the nearest pixel its layer shows at rest "
                   "(bunraku.bench.carried).</p>")
        rows = [[_e(k), _num(v["characters"]), _num(v["cos_mean"]), _num(v["cos_median"]),
                 f'{v["usable"]}/{v["characters"]}', _num(v["mag_median"])]
                + [_num(v["per_param"].get(p, {}).get("cos")) for p in VOCAB_8]
                for k, v in made.items()]
        out.append(_table(["made rig", "characters", "cosine mean", "median", "≥ 0.80", "magnitude ratio",
                           *VOCAB_8], rows))
    model = s2.get("model")
    if model:
        others = [k for k in s2 if k != "model"]
        rows = []
        for p, v in model["per_param"].items():
            rows.append([_e(p), _num(v["characters"]), _num(v["cos"]), _num(v["cos_area"]), _num(v["mag_median"])]
                        + [_num(s2[k]["per_param"].get(p, {}).get("cos")) for k in others])
        out.append("<h3>Per parameter (the model)</h3>")
        out.append(_table(["parameter", "characters", "cosine", "area-cos", "magnitude ratio",
                           *[f"cosine: {k}" for k in others]], rows))
    return "".join(out)


def _viewer_section(doc: dict) -> str:
    s = doc.get("summary") or {}
    out = ["<h2 id=viewer>What a viewer sees</h2><p class=note>Pixel change: 1 − Σ|ours − artist| / "
           "Σ|rest − artist| over the pixels the artist's key changes (1 = the artist's frame, 0 = standing "
           "still), the artist's layers and meshes with the predicted offsets. Loops: every rig plays rest → max "
           "→ rest → min → rest of each shared preview parameter at 512 px over white, scored frame by frame "
           "against the artist's rig; “still image” is the illustration held still. Holes: the artist's "
           "coverage our rig leaves transparent at each key of the paper's 8 parameters, and tears inside our "
           "own character, as a fraction of the character's area at rest.</p>"]
    groups = ("head", "body", "blink", "mouth", "other")
    rows = [[_e(k), _num(v["characters"]), _num(v["keys"]), _num(v["score_mean"]), _num(v["score_median"])]
            + [_num(v["per_group"].get(g, {}).get("score")) for g in groups] + [_num(v["key_psnr"], 2)]
            for k, v in s.get("pixels", {}).items()]
    out.append(_table(["method", "characters", "keys", "mean", "median", *groups, "key PSNR dB"], rows))
    rows = [[_e(k), _num(v["characters"]), _num(v.get("rest_psnr_median"), 2), _num(v.get("rest_ssim_median")),
             _num(v.get("anim_psnr_median"), 2)] for k, v in s.get("loops", {}).items()]
    out.append("<h3>Loops (medians over characters)</h3>")
    out.append(_table(["method", "characters", "rest PSNR dB", "rest SSIM", "animated PSNR dB"], rows))
    rows = [[_e(k), _num(v["characters"]), _num(v["hole_mean"], 4), _num(v["tear_mean"], 4)]
            for k, v in s.get("holes", {}).items()]
    out.append("<h3>Holes (means over characters)</h3>")
    out.append(_table(["method", "characters", "hole fraction", "tear fraction"], rows))
    rows = [[_e(k), _num(v["eyes"]), _num(v["iris_shut_median"]), _num(v["mouths"]),
             _num(v["mouth_ratio_median"]) if k != "artist" else "1 (the reference)"]
            for k, v in s.get("closure", {}).items()]
    out.append("<h3>Blink and mouth (medians)</h3><p class=note>Iris left visible when shut: the pixels the "
               "iris layers change at EyeOpen = 0 over those at rest (the artist's rig ≈ 0). Mouth opening: "
               "the pixels MouthOpenY's maximum changes around the artist's mouth, ours over the artist's "
               "(bunraku.bench.closure).</p>")
    out.append(_table(["rig", "eyes", "iris left visible when shut", "mouths", "mouth opening ratio"], rows))
    return "".join(out)


def worst(rows: list[dict], column: str, higher_is_better: bool, count: int = 10) -> list[dict]:
    """The ``count`` rows worst by ``column`` (rows without a finite value left out), worst
    first, ties by name."""
    have = [r for r in rows if isinstance(r.get(column), (int, float)) and math.isfinite(r[column])]
    return sorted(have, key=lambda r: ((r[column] if higher_is_better else -r[column]), r["name"]))[:count]


def _gallery(doc: dict, pictures: dict, metrics: list[tuple[str, str, bool]], count: int = 10) -> str:
    rows = doc.get("characters", [])
    out = ["<h2 id=gallery>Failure gallery</h2><p class=note>The worst characters per metric, worst first.</p>"]
    for col, title, higher in metrics:
        bad = worst(rows, col, higher, count)
        if not bad:
            continue
        kind = GALLERY_PICTURE[col.split(" ", 1)[0]]
        out.append(f"<h3>{_e(title)} ({'lowest' if higher else 'highest'} {len(bad)})</h3><div class=gallery>")
        for r in bad:
            src = pictures.get(r["name"], {}).get(kind)
            out.append(f'<figure><a href="#{_anchor(r["name"])}">{_img(src, r["name"])}</a>'
                       f'<figcaption>{_e(r["name"])}: {_num(r[col])}</figcaption></figure>')
        out.append("</div>")
    return "".join(out)


#: Sections of a character's row (``"SECTION METHOD: FIELD"`` columns) and their titles.
SECTIONS = {"stage1": "Stage 1", "stage2": "Stage 2 on artist layers", "made": "Stage 2 on the made rigs", "pixels": "pixel change reproduced",
            "loops": "loops", "holes": "holes", "closure": "blink and mouth"}


def _grouped(row: dict) -> str:
    """A character's row as one small table per section: a line per method, a column per
    field."""
    out = []
    for sec, title in SECTIONS.items():
        cells: dict[str, dict[str, object]] = {}
        for k, v in row.items():
            if k.startswith(sec + " ") and ": " in k:
                method, field = k[len(sec) + 1:].rsplit(": ", 1)
                cells.setdefault(method, {})[field] = v
        fields = list(dict.fromkeys(f for per in cells.values() for f in per))
        if cells:
            digits = 4 if sec == "holes" else 3
            out.append(_table([title, *fields], [[_e(m), *(_num(per.get(f), digits) for f in fields)]
                                                 for m, per in cells.items()], "compact"))
    return '<div class="groups">' + "".join(out) + "</div>"


def _characters(doc: dict, pictures: dict) -> str:
    out = ["<h2 id=characters>Per character</h2>"]
    models = {m["name"]: m for m in doc.get("models", [])}
    for r in doc.get("characters", []):
        name = r["name"]
        m = models.get(name, {})
        cells = _grouped(r)
        pics = pictures.get(name, {})
        loops = m.get("loops", {})
        out.append(f'<details id="{_anchor(name)}"><summary>{_e(name)} <span class=note>({_e(m.get("path", ""))}, '
                   f'{r.get("gt_layers")} ground-truth layers)</span></summary>'
                   + cells
                   + '<div class=pics><p>Stage 1: ground-truth parts (top) and predicted layers (bottom)</p>'
                   + _img(pics.get("strip"), f"{name}: Stage 1 strip")
                   + "<p>Artist vs ours per key (rest | artist | ours | difference)</p>"
                   + _img(pics.get("sheet"), f"{name}: contact sheet")
                   + f"<p>Loops: the artist's rig (left) and {_e(doc['methods']['made'][0])} (right); "
                     f"parameters {_e(', '.join(loops.get('params', [])) or 'none')}</p>"
                   + _img(pics.get("loop"), f"{name}: loop pair")
                   + "</div></details>")
    return "".join(out)


def _timings(timings: dict) -> str:
    models = timings.get("models", {})
    phases = list(dict.fromkeys(p for v in models.values() for p in v["phases"]))
    rows = [[_e(n), "yes" if v.get("cached") else "no"] + [_num(v["phases"].get(p), 2) for p in phases]
            + [_num(v["seconds"], 2)] for n, v in models.items()]
    if models:
        rows.append(["<b>total</b>", ""] + [_num(sum(v["phases"].get(p, 0.0) for v in models.values()), 2)
                                             for p in phases] + [_num(sum(v["seconds"] for v in models.values()), 2)])
    run = timings.get("run", {})
    return ("<h2 id=timings>Timings (seconds per phase)</h2>"
            f"<p class=note>This run: {run.get('computed', 0)} computed, {run.get('cached', 0)} from the cache "
            f"(their times are the run that computed them), {run.get('workers', 1)} worker(s).</p>"
            + _table(["character", "cached", *phases, "total"], rows))


def render_html(doc: dict, timings: dict, pictures: dict[str, dict[str, str]],
                gallery: list[tuple[str, str, bool]]) -> str:
    """The page. ``pictures``: {character: {"strip" | "sheet" | "loop": path relative to
    the page}}; ``gallery``: (column, title, higher is better) per failure-gallery metric."""
    o = doc["options"]
    failed = doc.get("failed", [])
    scored = len(doc.get("characters", []))
    parts = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        "<meta name=viewport content='width=device-width,initial-scale=1'>",
        f"<title>Live2D-Bench: {scored} characters</title><style>{CSS}</style></head><body>",
        "<h1>Live2D-Bench report</h1>",
        f"<p>{scored} characters scored, {len(failed)} not. Stage 1: <code>{_e(o['stage1'])}</code>; "
        f"Stage 2 checkpoint: <code>{_e(o['checkpoint'])}</code>; {o['frames']} frames per loop. "
        "Every model is drawn at its rest pose at 512 px over white; that picture is the illustration, "
        "rigged as <code>bunraku rig</code> rigs it and scored against the artist's own rig. "
        "A checkpoint scores the characters it was trained on as well as the others: the shipped ones were "
        "trained on Live2D's original characters, so on those these are not held-out figures.</p>",
        "<p><a href=#stage1>Stage 1</a> · <a href=#stage2>Stage 2</a> · <a href=#viewer>What a viewer sees</a> · "
        "<a href=#gallery>Failure gallery</a> · <a href=#characters>Per character</a> · "
        "<a href=#failed>Not scored</a> · <a href=#timings>Timings</a></p>",
        "<h2 id=summary>Summary</h2>", _summary_table(doc) if scored else "<p>No character was scored.</p>",
        _stage1_section(doc), _stage2_section(doc), _viewer_section(doc),
        _gallery(doc, pictures, gallery), _characters(doc, pictures),
        "<h2 id=failed>Models not scored</h2>",
        (_table(["model", "status", "reason"], [[_e(f["path"]), _e(f["status"]), _e(f["reason"])] for f in failed])
         if failed else "<p>None.</p>"),
        _timings(timings),
        "<h2>Not measured</h2><ul>" + "".join(f"<li>{_e(t)}</li>" for t in NOT_MEASURED) + "</ul>",
        "</body></html>\n",
    ]
    return "".join(parts)


def write_report(report_dir: Path | str, doc: dict, timings: dict, images: dict[str, dict[str, Path]],
                 gallery: list[tuple[str, str, bool]], force: bool = False,
                 link: Callable[[Path, Path], None] | None = None) -> Path:
    """Write the report into ``report_dir`` (which exists): ``images/NAME-KIND.EXT`` from
    ``images`` {character: {kind: picture file}} (``link(src, dst)`` puts each in place;
    default a copy), then ``results.json``, ``results.csv``, ``timings.json`` and last
    ``report.html``. Each output is atomic; ``force`` lets each replace a previous one."""
    import shutil

    report_dir = Path(report_dir)
    put = link or (lambda s, d: shutil.copyfile(s, d))
    pictures: dict[str, dict[str, str]] = {}
    with atomic_dir(report_dir / IMAGES, overwrite=force, kind="cache") as tmp:
        for name, kinds in images.items():
            for kind, src in kinds.items():
                fname = f"{name}-{kind}{Path(src).suffix}"
                put(Path(src), tmp / fname)
                pictures.setdefault(name, {})[kind] = f"{IMAGES}/{fname}"
    write_file(report_dir / "results.json", results_json(doc), overwrite=force)
    write_file(report_dir / "results.csv", results_csv(doc), overwrite=force)
    write_file(report_dir / "timings.json", (json.dumps(timings, indent=1) + "\n").encode(), overwrite=force)
    page = report_dir / "report.html"
    write_file(page, render_html(doc, timings, pictures, gallery).encode("utf-8"), overwrite=force)
    return page
