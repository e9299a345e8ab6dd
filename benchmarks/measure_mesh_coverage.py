"""The mesh coverage study (paper §3.4 and App. "Multi-component layers") on real layers.

Layers are cut from the Cubism 3+ sample models in ../shared/data (development data: the
cuts, overlays and results go under out/, never into the repository). A layer is one
drawable's art as drawn in its texture atlas: the atlas texels inside the bounding box of
the drawable's UV triangles (plus a margin) that belong to an alpha > 0 connected
component touching those triangles. So its rim is the artist's anti-aliased rim, and its
artist mesh is the drawable's UV mesh (which artists draw inside the silhouette).

    .venv/bin/python benchmarks/measure_mesh_coverage.py [--models 30] [--per-model 0]
    .venv/bin/python benchmarks/measure_mesh_coverage.py --bundles DIR   # bunraku import output

prints the tables in docs/mesh.md and writes out/mesh/{atlas,bundles}/coverage.json plus
overlays of the worst layers.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from PIL import Image
from tqdm import tqdm

from bunraku.mesh import extend_artist_mesh, grid_mesh, mesh_from_alpha, mesh_stats
from bunraku.mesh.overlay import overlay

REPO = Path(__file__).resolve().parents[1]

SAMPLES = REPO.parent / "shared" / "data" / "live2d-samples" / "cubism3"
OUT = REPO / "out" / "mesh"
MARGIN = 8  # texels around a drawable's UV box, to catch rim drawn outside its mesh


class _Vec2(ctypes.Structure):
    _fields_ = [("x", ctypes.c_float), ("y", ctypes.c_float)]


def _core():
    # live2d-py's extension links the official Core; load it without importing the
    # package (whose import prints a banner).
    pkg = Path(importlib.util.find_spec("live2d").submodule_search_locations[0])
    lib = ctypes.CDLL(str(pkg / "_live2d.so"))
    P, U, I = ctypes.c_void_p, ctypes.c_uint, ctypes.c_int
    sig = {
        "csmReviveMocInPlace": (P, [P, U]), "csmGetSizeofModel": (U, [P]),
        "csmInitializeModelInPlace": (P, [P, P, U]), "csmUpdateModel": (None, [P]),
        "csmGetDrawableCount": (I, [P]),
        "csmGetDrawableIds": (ctypes.POINTER(ctypes.c_char_p), [P]),
        "csmGetDrawableTextureIndices": (ctypes.POINTER(I), [P]),
        "csmGetDrawableVertexCounts": (ctypes.POINTER(I), [P]),
        "csmGetDrawableVertexUvs": (ctypes.POINTER(ctypes.POINTER(_Vec2)), [P]),
        "csmGetDrawableIndexCounts": (ctypes.POINTER(I), [P]),
        "csmGetDrawableIndices": (ctypes.POINTER(ctypes.POINTER(ctypes.c_ushort)), [P]),
        "csmGetDrawableOpacities": (ctypes.POINTER(ctypes.c_float), [P]),
        "csmGetDrawableDynamicFlags": (ctypes.POINTER(ctypes.c_ubyte), [P]),
    }
    for name, (res, args) in sig.items():
        f = getattr(lib, name)
        f.restype, f.argtypes = res, args
    return lib


@contextlib.contextmanager
def _quiet_stdout():
    """The Core prints its version to the C stdout at every moc load."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _aligned(nbytes: int, align: int):
    raw = ctypes.create_string_buffer(nbytes + align)
    off = (-ctypes.addressof(raw)) % align
    return raw, ctypes.addressof(raw) + off


def drawables(lib, model_json: Path):
    """([(id, texture index, uv (n, 2) v up, indices (m, 3)) of the drawables visible at
    rest (Core visibility flag, opacity > 0)], [texture paths])."""
    ref = json.loads(model_json.read_text(encoding="utf-8"))["FileReferences"]
    moc = (model_json.parent / ref["Moc"]).read_bytes()
    keep = []
    mraw, maddr = _aligned(len(moc), 64)
    ctypes.memmove(maddr, moc, len(moc))
    keep.append(mraw)
    mp = lib.csmReviveMocInPlace(maddr, len(moc))
    size = lib.csmGetSizeofModel(mp)
    draw, daddr = _aligned(size, 16)
    keep.append(draw)
    model = lib.csmInitializeModelInPlace(mp, daddr, size)
    lib.csmUpdateModel(model)
    n = lib.csmGetDrawableCount(model)
    ids, tex = lib.csmGetDrawableIds(model), lib.csmGetDrawableTextureIndices(model)
    vc, uvs = lib.csmGetDrawableVertexCounts(model), lib.csmGetDrawableVertexUvs(model)
    ic, ind = lib.csmGetDrawableIndexCounts(model), lib.csmGetDrawableIndices(model)
    op, fl = lib.csmGetDrawableOpacities(model), lib.csmGetDrawableDynamicFlags(model)
    out = []
    for i in range(n):
        if not (fl[i] & 1) or op[i] <= 0 or ic[i] < 3:
            continue
        uv = np.ctypeslib.as_array(ctypes.cast(uvs[i], ctypes.POINTER(ctypes.c_float)),
                                   (vc[i] * 2,)).reshape(-1, 2).astype(np.float64)
        tri = np.ctypeslib.as_array(ind[i], (ic[i],)).reshape(-1, 3).astype(np.int32)
        out.append((ids[i].decode(), int(tex[i]), uv, tri))
    del keep
    return out, [(model_json.parent / t) for t in ref["Textures"]]


def cut_layer(atlas: np.ndarray, uv: np.ndarray, tri: np.ndarray):
    """One drawable's art from its atlas -> (rgba (h, w, 4), artist vertices in the cut's
    texture pixels (n, 2), triangles) or None when nothing is drawn there."""
    H, W = atlas.shape[:2]
    px = np.stack([uv[:, 0] * W, (1 - uv[:, 1]) * H], axis=1)
    x0 = max(0, int(np.floor(px[:, 0].min())) - MARGIN)
    y0 = max(0, int(np.floor(px[:, 1].min())) - MARGIN)
    x1 = min(W, int(np.ceil(px[:, 0].max())) + MARGIN)
    y1 = min(H, int(np.ceil(px[:, 1].max())) + MARGIN)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    crop = atlas[y0:y1, x0:x1]
    local = px - (x0, y0)
    touch = np.zeros(crop.shape[:2], np.uint8)
    pts = np.round((local - 0.5) * 16).astype(np.int32)  # texel centres, 4 sub-pixel bits
    cv2.fillPoly(touch, list(pts[tri].reshape(-1, 3, 1, 2)), 255, cv2.LINE_8, 4)
    n, lab = cv2.connectedComponents((crop[:, :, 3] > 0).astype(np.uint8), connectivity=8)
    hit = np.unique(lab[(touch > 0) & (lab > 0)])
    if len(hit) == 0:
        return None
    keep = np.isin(lab, hit)
    rgba = crop.copy()
    rgba[~keep] = 0
    if not (rgba[:, :, 3] >= 8).any():
        return None
    return rgba, local, tri


def load_layers(models: int, per_model: int):
    lib = _core()
    files = sorted(SAMPLES.glob("*/*.model3.json"))[:models]
    layers = []
    for f in tqdm(files, desc="cutting layers", unit="model"):
        with _quiet_stdout():
            ds, textures = drawables(lib, f)
        atlases = {}
        got = 0
        for did, ti, uv, tri in ds:
            if ti not in atlases:
                atlases[ti] = np.asarray(Image.open(textures[ti]).convert("RGBA"))
            cut = cut_layer(atlases[ti], uv, tri)
            if cut is None:
                continue
            layers.append((f"{f.parent.name}/{f.stem.split('.')[0]}/{did}",) + cut)
            got += 1
            if per_model and got >= per_model:
                break
    return layers


def bundle_layers(folder: Path):
    """Layers of Bunraku bundles (``bunraku import`` output): texture, artist mesh in the
    texture's pixels (its UVs times the texture size), triangles."""
    from bunraku.rig import load

    layers = []
    for path in tqdm(sorted(Path(folder).glob("*.bunraku")), desc="loading bundles", unit="rig"):
        for l in load(path).layers:
            h, w = l.texture.shape[:2]
            if not (l.texture[:, :, 3] >= 8).any():
                continue
            layers.append((f"{path.stem}/{l.id}", l.texture,
                           l.mesh.uvs.astype(np.float64) * (w, h), l.mesh.triangles))
    return layers


def noise_floor(alpha: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Add a Stage-1-like imperceptible floor: alpha in 1..4 on transparent texels of the
    layer's box, on the paper's measured share (alpha > 0 marks 78% of the box where
    alpha > 4 marks 52%, §3.4)."""
    a = alpha.copy()
    empty = a == 0
    frac = min(1.0, (0.78 - 0.52) / max(1e-9, 1 - 0.52))
    hit = empty & (rng.random(a.shape) < frac)
    a[hit] = rng.integers(1, 5, int(hit.sum()), dtype=np.uint8)
    return a


def grid_for_coverage(alpha: np.ndarray, target: float, lo: int = 4, hi: int = 4096):
    """Smallest grid (all faces kept off the dilated mask dropped) reaching ``target``
    coverage, by bisection on the requested vertex count; its stats or None."""
    best = None
    s = mesh_stats(alpha, *_vt(grid_mesh(alpha, hi, drop_faces=True)))
    if s["coverage"] < target:
        return None
    best = s
    while hi - lo > max(1, lo // 20):
        mid = (lo + hi) // 2
        s = mesh_stats(alpha, *_vt(grid_mesh(alpha, mid, drop_faces=True)))
        if s["coverage"] >= target:
            hi, best = mid, s
        else:
            lo = mid
    return best


def _vt(m):
    return m.vertices_px, m.triangles


def summary(cov: list[float]) -> dict:
    c = np.asarray(cov)
    return {"mean": float(c.mean()), "median": float(np.median(c)),
            "p5": float(np.percentile(c, 5)), "worst": float(c.min()),
            "below_0.99": int((c < 0.99).sum()), "n": int(len(c))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=int, default=30, help="how many sample models (sorted)")
    ap.add_argument("--per-model", type=int, default=0, help="cap layers per model (0: all)")
    ap.add_argument("--grid-layers", type=int, default=150,
                    help="layers (evenly spaced) for the grid-at-equal-coverage sweep")
    ap.add_argument("--budget", type=int, default=110)
    ap.add_argument("--bundles", type=Path,
                    help="measure the layers of the bundles in this folder (bunraku import) "
                         "instead of atlas cuts")
    args = ap.parse_args(argv)
    if args.bundles:
        layers = bundle_layers(args.bundles)
    elif SAMPLES.is_dir():
        layers = load_layers(args.models, args.per_model)
    else:
        print(f"{SAMPLES} is absent: this study needs the Cubism sample models", file=sys.stderr)
        return 2
    out_dir = OUT / ("bundles" if args.bundles else "atlas")
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    conds = {
        "ours (alpha>4, 3 px, all faces, hull guard)": dict(),
        "paper recipe (no hull guard)": dict(hull_guard=False),
        "paper, no dilation": dict(hull_guard=False, dilate_px=0),
        "paper, faces dropped": dict(hull_guard=False, drop_faces=True),
        "ours, faces dropped": dict(drop_faces=True),
    }
    rows = {k: [] for k in conds}
    extra = {"artist": [], "artist_extended": [], "noise_t0": [], "noise_t4": [], "times_ms": [],
             "sizes": [], "vertices": [], "faces": []}
    per_layer = []
    for name, rgba, av, at in tqdm(layers, desc="meshing", unit="layer"):
        a = np.ascontiguousarray(rgba[:, :, 3])
        rec = {"layer": name, "size": list(a.shape[::-1])}
        for k, kw in conds.items():
            m = mesh_from_alpha(a, budget=args.budget, **kw)
            s = mesh_stats(a, m.vertices_px, m.triangles)
            rows[k].append(s)
            rec[k] = s
        t = []
        for _ in range(5):
            t0 = time.perf_counter()
            mesh_from_alpha(a, budget=args.budget)
            t.append(time.perf_counter() - t0)
        extra["times_ms"].append(1000 * float(np.median(t)))
        extra["sizes"].append(max(a.shape))
        extra["artist"].append(mesh_stats(a, av, at))
        ev, et, _ = extend_artist_mesh(a, av, at)
        extra["artist_extended"].append(mesh_stats(a, ev, et))
        na = noise_floor(a, rng)
        for thr, key in ((0, "noise_t0"), (4, "noise_t4")):
            m = mesh_from_alpha(na, budget=args.budget, threshold=thr)
            extra[key].append(mesh_stats(na, m.vertices_px, m.triangles))
        per_layer.append(rec)
    ours = next(iter(conds))
    # Grid at equal coverage on an evenly spaced subset (each sweep is ~10 meshes).
    idx = np.unique(np.linspace(0, len(layers) - 1, min(args.grid_layers, len(layers))).astype(int))
    grid_rows = []
    for i in tqdm(idx, desc="grid sweep", unit="layer"):
        a = np.ascontiguousarray(layers[i][1][:, :, 3])
        o = per_layer[i][ours]
        od = per_layer[i]["ours, faces dropped"]
        grid_rows.append({
            "layer": layers[i][0], "ours": o, "ours_dropped": od,
            "grid_equal_coverage": grid_for_coverage(a, o["coverage"]),
            "grid_equal_coverage_dropped": grid_for_coverage(a, od["coverage"]),
            "grid_full_same_count": mesh_stats(a, *_vt(grid_mesh(a, o["vertices"])))})

    src = f"the bundles in {args.bundles}" if args.bundles else f"{args.models} models' atlases"
    print(f"\n{len(layers)} layers from {src}; longest side median "
          f"{np.median(extra['sizes']):.0f} px (p5 {np.percentile(extra['sizes'], 5):.0f}, "
          f"max {max(extra['sizes'])})\n")
    print("| condition | mean | median | p5 | worst | < 0.99 | vertices | faces |")
    print("|---|---|---|---|---|---|---|---|")
    table = {}
    for k in list(conds) + ["artist", "artist_extended"]:
        rs = rows[k] if k in rows else extra[k]
        sm = summary([r["coverage"] for r in rs])
        sm["vertices"] = float(np.mean([r["vertices"] for r in rs]))
        sm["faces"] = float(np.mean([r["faces"] for r in rs]))
        table[k] = sm
        print(f"| {k} | {sm['mean']:.4f} | {sm['median']:.4f} | {sm['p5']:.4f} | "
              f"{sm['worst']:.4f} | {sm['below_0.99']} of {sm['n']} | {sm['vertices']:.1f} | "
              f"{sm['faces']:.1f} |")
    print("\nSimulated Stage-1 noise floor (alpha 1..4 on transparent box texels):")
    print("| threshold | coverage mean | mesh area / box | vertices |")
    print("|---|---|---|---|")
    for thr, key in ((0, "noise_t0"), (4, "noise_t4")):
        rs = extra[key]
        print(f"| alpha > {thr} | {np.mean([r['coverage'] for r in rs]):.4f} | "
              f"{np.mean([r['mesh_area_over_box'] for r in rs]):.3f} | "
              f"{np.mean([r['vertices'] for r in rs]):.1f} |")
    print("\nGrid with faces off the dilated mask dropped, smallest reaching the coverage of:")
    print("| ours as | layers reaching it | ours vertices (mean / median) | grid vertices "
          "(mean / median) | ours faces | grid faces | tokens vs grid |")
    print("|---|---|---|---|---|---|---|")
    for key, okey, lab in (("grid_equal_coverage", "ours", "all faces kept"),
                           ("grid_equal_coverage_dropped", "ours_dropped", "faces dropped too")):
        ok = [r for r in grid_rows if r[key] is not None]
        if not ok:
            print(f"| {lab} | 0 of {len(grid_rows)} | | | | | |")
            continue
        ov = np.array([r[okey]["vertices"] for r in ok])
        gv = np.array([r[key]["vertices"] for r in ok])
        of = np.array([r[okey]["faces"] for r in ok])
        gf = np.array([r[key]["faces"] for r in ok])
        print(f"| {lab} | {len(ok)} of {len(grid_rows)} | {ov.mean():.1f} / {np.median(ov):.0f} | "
              f"{gv.mean():.1f} / {np.median(gv):.0f} | {of.mean():.1f} | {gf.mean():.1f} | "
              f"{100 * (1 - ov.sum() / gv.sum()):.0f}% fewer |")
    print("\nPlacement at alpha > 0 (the paper's comparison), full box grid at our vertex count:")
    print("| mesh | on-content vertices | mesh area / box | silhouette IoU |")
    print("|---|---|---|---|")
    for key, lab in ((ours, "ours"), (None, "grid, all faces")):
        rs = [r["ours"] if key else r["grid_full_same_count"] for r in grid_rows]
        print(f"| {lab} | {np.mean([r['on_content'] for r in rs]):.3f} | "
              f"{np.mean([r['mesh_area_over_box'] for r in rs]):.3f} | "
              f"{np.mean([r['silhouette_iou'] for r in rs]):.3f} |")
    tm = np.array(extra["times_ms"])
    print(f"\nmesh_from_alpha time per layer (median of 5 each): median {np.median(tm):.2f} ms, "
          f"p95 {np.percentile(tm, 95):.2f} ms, max {tm.max():.2f} ms")
    worst = sorted(range(len(per_layer)), key=lambda i: per_layer[i][ours]["coverage"])[:4]
    for rank, i in enumerate(worst):
        name, rgba = layers[i][0], layers[i][1]
        m = mesh_from_alpha(rgba[:, :, 3], budget=args.budget)
        p = out_dir / f"worst{rank}.png"
        Image.fromarray(overlay(rgba, m.vertices_px, m.triangles, m.boundary_count)).save(p)
        print(f"worst {rank}: {name} coverage {per_layer[i][ours]['coverage']:.4f} -> {p}")
    (out_dir / "coverage.json").write_text(json.dumps(
        {"table": table, "times_ms": extra["times_ms"], "grid": grid_rows,
         "layers": per_layer}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
