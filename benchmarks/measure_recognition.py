"""Layer recognition held out: label accuracy of the pixel recogniser against the name
rules, per part group, on character-level folds (the folds Stage 2's CV uses), and on
third-party files with a recogniser trained on every Live2D original; with ``--stage2``,
Stage 2's direction cosine with names as drawn, stripped and shuffled.

    python benchmarks/measure_recognition.py BUNDLES_DIR [--folds 3] [--stage2] [--members K] [--json OUT]

BUNDLES_DIR holds `bunraku import` bundles of the corpus and, beside it, the packs
`pack-artist` and `pack-gen` (docs/stage2.md, "To reproduce"). Scored layers: those
whose label came from a name rule (not the importer's fallback).

Stage 2 conditions (labels through ``bunraku.recognize.label_rig``, as `bunraku animate`
makes them): *named* — the artists' names, ``--labels auto``; *names only, stripped* —
every layer called ``Layer i`` with no part, ``--labels names`` (what the tool did before
the recogniser: every layer the fallback class); *stripped* — the same names,
``--labels auto`` (pixels everywhere); *shuffled* — the names, parts and their classes
permuted among the layers (seeded), ``--labels auto``. On the CV folds the Stage 2 model
(the shipped config) and the recogniser are trained on the other folds; on the
third-party files they are the shipped ones.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bunraku.animate.appearance import get_encoder  # noqa: E402
from bunraku.corpus.characters import licence_category  # noqa: E402
from bunraku.decompose.names import classify as name_classify  # noqa: E402
from bunraku.recognize.labels import recognise_described  # noqa: E402
from bunraku.recognize.model import ENCODER, stem_of  # noqa: E402
from bunraku.recognize.votes import load_segnet  # noqa: E402
from bunraku.rig.bundle import load  # noqa: E402
from bunraku.rig.taxonomy import CLASSES  # noqa: E402
from bunraku.train.pack import bundle_group, bundle_name, find_bundles  # noqa: E402
from bunraku.train.recognizer import VARIANTS, fit, rows_of  # noqa: E402

#: Part groups Stage 2 depends on most; a stem belongs to the first group naming it.
GROUPS = {
    "face skin": ("face/skin",),
    "eyes": ("eyes/white", "eyes/iris", "eyes/lash"),
    "brows": ("eyes/brow",),
    "mouth": ("mouth/lips", "mouth/inner"),
    "hair": ("hair/front", "hair/side", "hair/back", "hair/tail"),
    "torso": ("torso/neck", "torso/body", "torso/garment"),
}


def predict(rec, rows):
    return recognise_described(rec, rows.base, rows.cover, rows.phi).subclass


def name_labels(rig):
    """What the name rules give each layer of a bundle (its name, then its part)."""
    out = []
    for l in rig.layers:
        cx = l.box[0] + l.box[2] / 2.0
        m = name_classify([l.name, l.part], cx, rig.canvas.width)
        out.append(m.subclass)
    return out


def score(pairs):
    """pairs: (truth subclass, predicted subclass) -> top-1 stem, full subclass, per group,
    side accuracy over paired parts whose stem is right."""
    t = np.array([stem_of(a) for a, _ in pairs])
    p = np.array([stem_of(b) for _, b in pairs])
    full = np.array([a == b for a, b in pairs])
    out = {"layers": len(pairs), "stem_top1": float((t == p).mean()), "subclass_top1": float(full.mean())}
    paired = np.array([a.endswith(("_l", "_r")) for a, _ in pairs]) & (t == p)
    out["side"] = float(full[paired].mean()) if paired.any() else float("nan")
    for g, stems in GROUPS.items():
        m = np.isin(t, stems)
        out[g] = float((t[m] == p[m]).mean()) if m.any() else float("nan")
        out[g + " n"] = int(m.sum())
    # the paper's eight classes: is an eye part called an eye part, whichever one
    tc, pc = np.array([s.split("/")[0] for s in t]), np.array([s.split("/")[0] for s in p])
    out["class_top1"] = float((tc == pc).mean())
    for c in CLASSES:
        m = tc == c
        out["class " + c] = float((pc[m] == c).mean()) if m.any() else float("nan")
    return out


def conditions(rig, seed: int = 0):
    """{condition: (rig with names as the condition has them, labels mode)}."""
    import dataclasses

    stripped = dataclasses.replace(rig, layers=[dataclasses.replace(l, name=f"Layer {i + 1}", part="",
                                                                    cls="torso/accessory")
                                                for i, l in enumerate(rig.layers)])
    perm = np.random.default_rng(seed).permutation(len(rig.layers))
    shuffled = dataclasses.replace(rig, layers=[
        dataclasses.replace(l, name=rig.layers[j].name, part=rig.layers[j].part, cls=rig.layers[j].cls)
        for l, j in zip(rig.layers, perm)])
    return {"named": (rig, "auto"), "names only, stripped": (stripped, "names"),
            "stripped": (stripped, "auto"), "shuffled": (shuffled, "auto")}


def stage2_rows(predictor, characters, rigs, recogniser):
    """{condition: summary} for characters scored with the labels each condition gives."""
    import dataclasses

    from bunraku.bench.stage2 import evaluate
    from bunraku.recognize import label_rig

    triples: dict[str, list] = {}
    for c in characters:
        rig = rigs[c.name]
        for cond, (r, mode) in conditions(rig).items():
            labelled, _ = label_rig(r, mode, recogniser=recogniser)
            by_name = {l.name: lab.cls for l, lab in zip(rig.layers, labelled.layers)}
            cls = [by_name.get(n, k) for n, k in zip(c.names, c.cls)]
            triples.setdefault(cond, []).extend(evaluate(predictor, [dataclasses.replace(c, cls=cls)]))
    return triples


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundles")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-votes", action="store_true", help="leave the segmentation network's votes out")
    ap.add_argument("--cache", default=None, help="keep the descriptors in this file (reused when it exists)")
    ap.add_argument("--stage2", action="store_true", help="also score Stage 2 under the label conditions")
    ap.add_argument("--members", type=int, default=4, help="--stage2: ensemble size of each fold's model")
    args = ap.parse_args()
    t0 = time.perf_counter()
    chars = []
    for p in find_bundles([args.bundles]):
        rig = load(p)
        name, group = bundle_name(p), bundle_group(p, rig)
        chars.append((name, group, rig))
    orig = [c for c in chars if licence_category(c[1]) == "live2d-original"]
    third = [c for c in chars if licence_category(c[1]) != "live2d-original"]
    segnet = None if args.no_votes else load_segnet()
    encoder = get_encoder(ENCODER)
    if args.cache and Path(args.cache).is_file():
        rows, third_rows = pickle.loads(Path(args.cache).read_bytes())
    else:
        rows = {(n, v): rows_of(r, n, g, v, seed=i, segnet=segnet, encoder=encoder)
                for i, (n, g, r) in enumerate(orig) for v in VARIANTS}
        third_rows = {n: rows_of(r, n, g, "as-drawn", segnet=segnet, encoder=encoder) for n, g, r in third}
        if args.cache:
            Path(args.cache).write_bytes(pickle.dumps((rows, third_rows)))
    print(f"features: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    # the Stage 2 CV folds: whole groups, dealt by size
    from bunraku.train.eval import kfold
    from bunraku.train.pack import load_packs

    groups = sorted({g for _, g, _ in orig})
    try:
        pack_chars = load_packs([str(Path(args.bundles).parent / "pack-artist")])[0]
        fold_of = {c.group: f for c, f in zip(pack_chars, kfold(pack_chars, args.folds))}
    except Exception:  # no pack beside the bundles: deal groups round-robin
        fold_of = {g: i % args.folds for i, g in enumerate(groups)}
    pix, names = [], []
    s2: dict[str, list] = {}
    if args.stage2:
        from bunraku.bench.stage2 import ModelPredictor, summarise
        from bunraku.train import configs as C
        from bunraku.train.loop import train_ensemble

        recipe = C.CONFIGS["shipped"]
        vocab = C.vocabulary(recipe.vocab)
        s2_chars, s2_manifests = load_packs([str(Path(args.bundles).parent / p) for p in ("pack-artist", "pack-gen")])
        mcfg = C.model_for_data(recipe, s2_manifests[0]["feature_dim"])
        rigs = {n: r for n, _, r in orig}
    for f in range(args.folds):
        tr = [rw for (n, v), rw in rows.items() if fold_of.get(rw.group, -1) != f]
        rec = fit(tr)
        if args.stage2:
            tr_c = [c for c in s2_chars if fold_of.get(c.group, -1) != f]
            te_c = [c for c in s2_chars if fold_of.get(c.group, -1) == f and not c.augmented]
            model, _ = train_ensemble(tr_c, vocab, mcfg, recipe.train, args.members, progress=False)
            for k, v in stage2_rows(ModelPredictor(model, vocab), te_c, rigs, (rec, segnet, encoder)).items():
                s2.setdefault("cv " + k, []).extend(v)
        for n, g, rig in orig:
            if fold_of.get(g, -1) != f:
                continue
            rw = rows[(n, "as-drawn")]
            pred, nl = predict(rec, rw), name_labels(rig)
            for i, l in enumerate(rig.layers):
                if rw.stem[i] >= 0:
                    pix.append((l.cls, pred[i]))
                    names.append((l.cls, nl[i]))
        print(f"fold {f}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    rec = fit(list(rows.values()))
    tpix, tnames = [], []
    for n, _, rig in third:
        rw = third_rows[n]
        pred, nl = predict(rec, rw), name_labels(rig)
        for i, l in enumerate(rig.layers):
            if rw.stem[i] >= 0:
                tpix.append((l.cls, pred[i]))
                tnames.append((l.cls, nl[i]))
    if args.stage2:
        from bunraku.animate.checkpoint import load as load_ckpt
        from bunraku.train.pack import characters_from_bundles

        ckpt = load_ckpt(None)
        paths = [str(p) for p in find_bundles([args.bundles]) if bundle_name(p) in {n for n, _, _ in third}]
        t_chars, _ = characters_from_bundles(paths, ckpt.encoder)
        for k, v in stage2_rows(ModelPredictor(ckpt.model, ckpt.vocab), t_chars, {n: r for n, _, r in third},
                                (rec, segnet, encoder)).items():
            s2.setdefault("third-party " + k, []).extend(v)
    result = {"cv pixels": score(pix), "cv names (bundle rules)": score(names),
              "third-party pixels": score(tpix), "third-party names (bundle rules)": score(tnames),
              "stage2": {k: summarise(v) for k, v in s2.items()}, "stage2_members": args.members,
              "seconds": time.perf_counter() - t0}
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    for keys in (["layers", "stem_top1", "subclass_top1", "side", *GROUPS],
                 ["class_top1", *("class " + c for c in CLASSES)]):
        print("| labels | " + " | ".join(keys) + " |")
        print("|---|" + "---:|" * len(keys))
        for k, v in result.items():
            if k not in ("stage2", "seconds"):
                print(f"| {k} | " + " | ".join(f"{v[x]:.3f}" if isinstance(v[x], float) else str(v[x])
                                               for x in keys) + " |")
        print()
    if s2:
        print()
        print("| Stage 2 | cos mean | cos median | mag median | chars >= 0.80 |")
        print("|---|---:|---:|---:|---:|")
        for k, v in result["stage2"].items():
            print(f"| {k} | {v['cos_mean']:.3f} | {v['cos_median']:.3f} | {v['mag_median']:.3f} | "
                  f"{v['usable']}/{v['characters']} |")


if __name__ == "__main__":
    main()
