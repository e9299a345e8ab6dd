"""Fidelity of every importable model against its source runtime.

For each model (the npm cache of ``bunraku corpus fetch`` and the Cubism 3+ samples):
layers, vertices, parameters of the 8 and of the 24 present, the vertex error of
``pose()`` against the source runtime at every key, at the midpoints between keys and at
random combinations of 2-3 parameters (source canvas px), and the rest-pose PSNR of our
renderer against the source composite (and, for Cubism 3+, of the official Cubism
renderer against both). Writes ``out/import_fidelity.json`` and a Markdown table.

    .venv/bin/python benchmarks/measure_import_fidelity.py [--size 1024] [--no-official]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bunraku.corpus import bundle_names as _bundle_names
from bunraku.corpus import find_models, load_source
from bunraku.corpus.convert import to_rig
from bunraku.corpus.fetch import cache_dir
from bunraku.corpus.fidelity import Checker, over_white, source_composite
from bunraku.render.compare import psnr

REPO = Path(__file__).resolve().parents[1]


def official(model: Path, size: tuple[int, int]):
    try:
        from bunraku.cubism.official_render import OfficialRendererUnavailable, render_official
    except ImportError:
        return None, "bunraku.cubism.official_render absent"
    try:
        img = render_official(model, [{}], size)[0].astype(np.float32) / 255.0
    except OfficialRendererUnavailable as e:
        return None, str(e)
    return img, ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=None, help="npm corpus cache (default ~/.cache/bunraku/corpus)")
    ap.add_argument("--samples", default=str(REPO.parent / "shared/data/live2d-samples/cubism3"))
    ap.add_argument("--size", type=int, default=1024, help="longest side of the PSNR renders")
    ap.add_argument("--combos", type=int, default=24)
    ap.add_argument("--no-official", action="store_true")
    ap.add_argument("--out", default=str(REPO / "out/import_fidelity.json"))
    args = ap.parse_args()
    from bunraku.render.gl import Renderer

    models = []
    for root in (cache_dir(args.cache), Path(args.samples)):
        if root.is_dir():
            models += find_models(root)
    names = _bundle_names(models, ["cubism3" if m.name.lower().endswith(".model3.json") else "cubism2" for m in models])
    rows = []
    for m, name in tqdm(list(zip(models, names)), desc="fidelity", unit="model"):
        t = time.perf_counter()
        src = load_source(m)
        rig, rep = to_rig(src)
        t_import = time.perf_counter() - t
        c = Checker(src, rig)
        k, b, cb = c.keys(), c.between(), c.combos(args.combos)
        r = Renderer(rig, args.size)
        ours = r.render_premultiplied()
        r.release()
        size = (ours.shape[1], ours.shape[0])
        comp = source_composite(src, size)
        row = {
            "model": name,
            "path": str(m),
            "format": src.format,
            "moc_version": src.version,
            "layers": rep.layers,
            "vertices": rep.vertices,
            "params8": rep.params8,
            "params24": rep.params24,
            "tracks": rep.tracks,
            "dropped": {k2: len(v) for k2, v in rep.dropped.items()},
            "key": k.as_dict(),
            "between": b.as_dict(),
            "combos": cb.as_dict(),
            "psnr_ours_vs_composite": psnr(over_white(ours), over_white(comp), 1.0),
            "import_s": t_import,
            "taxonomy": rep.taxonomy,
        }
        if src.format == "cubism3" and not args.no_official:
            off, why = official(m, size)
            if off is not None:
                row["psnr_official_vs_ours"] = psnr(over_white(off), over_white(ours), 1.0)
                row["psnr_official_vs_composite"] = psnr(over_white(off), over_white(comp), 1.0)
            else:
                row["official"] = why
        rows.append(row)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1))

    def f(x, nd=1):
        return "-" if x is None else (f"{x:.{nd}f}" if x < 1e3 else "inf")

    lines = [
        "| model | moc | layers | vertices | of 8 | of 24 | key max px | between max / mean px | combos max / mean px | PSNR ours | PSNR official-ours | PSNR official-composite | import s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['moc_version']} | {r['layers']} | {r['vertices']} | {r['params8']} | {r['params24']} | "
            f"{r['key']['max_px']:.1e} | {r['between']['max_px']:.2f} / {r['between']['mean_px']:.3f} | "
            f"{r['combos']['max_px']:.2f} / {r['combos']['mean_px']:.3f} | {f(r['psnr_ours_vs_composite'])} | "
            f"{f(r.get('psnr_official_vs_ours'))} | {f(r.get('psnr_official_vs_composite'))} | {r['import_s']:.2f} |"
        )
    table = "\n".join(lines)
    out.with_suffix(".md").write_text(table + "\n")
    print(table)
    worst = max(r["key"]["max_px"] for r in rows) if rows else float("nan")
    print(f"\n{len(rows)} models; worst key-reproduction error {worst:.2e} px (target < 0.01 px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
