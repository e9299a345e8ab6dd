"""``bunraku mesh LAYER.png``: build a layer's content-conforming mesh, report its
coverage, optionally draw it (-o) or print it as JSON (--json)."""

from __future__ import annotations

import json
import sys
import warnings

from bunraku.errors import UserError
from bunraku.fsio import check_output


def register(sub) -> None:
    p = sub.add_parser(
        "mesh", help="build the content-conforming mesh of one layer image",
        description="Build a layer's mesh from its alpha (alpha > 4/255, 3 px dilation, "
                    "all contours, jittered interior, Delaunay) and report its coverage "
                    "of perceptible texels (alpha >= 8/255).")
    p.add_argument("layer", help="the layer, an RGBA image (PNG)")
    p.add_argument("-o", "--output", metavar="OVERLAY.png",
                   help="write a picture of the mesh over the layer (uncovered texels red)")
    p.add_argument("--json", action="store_true",
                   help="print vertices (texture pixels, x right, y down), triangles and figures")
    p.add_argument("--budget", type=int, default=110, metavar="N",
                   help="target vertex count (default 110, the paper's; a few thousand at most)")
    p.add_argument("--seed", type=int, default=0, help="seed of the interior jitter, >= 0 (default 0)")
    p.add_argument("--force", action="store_true", help="replace an existing overlay file")
    p.set_defaults(func=run)


def check_args(budget: int, seed: int) -> None:
    """Raise ``UserError`` for a vertex budget outside [MIN_BUDGET, MAX_BUDGET] (above it
    the interior lattice alone costs gigabytes) or a negative seed (NumPy refuses it)."""
    from bunraku.mesh.alpha import MAX_BUDGET, MIN_BUDGET

    if not MIN_BUDGET <= budget <= MAX_BUDGET:
        raise UserError(f"--budget {budget}: must be {MIN_BUDGET} to {MAX_BUDGET} vertices "
                        f"(a layer mesh needs a few hundred at most)")
    if seed < 0:
        raise UserError(f"--seed {seed}: must be >= 0")


def run(args) -> int:
    from bunraku.images import read_rgba
    from bunraku.mesh.alpha import EmptyLayerWarning, mesh_from_alpha
    from bunraku.mesh.coverage import mesh_stats
    from bunraku.mesh.overlay import overlay
    from bunraku.render.video import write_png

    check_args(args.budget, args.seed)
    out = None
    if args.output:
        out = check_output(args.output, args.force)
        if out.suffix.lower() != ".png":
            raise UserError(f"{out}: the overlay is written as PNG; name it .png")
        if not out.parent.is_dir():
            raise UserError(f"{out}: folder {out.parent} does not exist")
    # One pixel limit for every reader, checked on the header; a 1-pixel-wide layer is
    # still a layer (it meshes to its texel squares).
    rgba = read_rgba(args.layer, min_side=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EmptyLayerWarning)
        m = mesh_from_alpha(rgba[:, :, 3], budget=args.budget, seed=args.seed)
    for w in caught:
        print(f"bunraku: warning: {args.layer}: {w.message}", file=sys.stderr)
    stats = mesh_stats(rgba[:, :, 3], m.vertices_px, m.triangles)
    if out is not None:
        write_png(overlay(rgba, m.vertices_px, m.triangles, m.boundary_count), out, overwrite=args.force)
    if args.json:
        h, w = rgba.shape[:2]
        print(json.dumps({
            "layer": str(args.layer), "width": w, "height": h,
            "budget": args.budget, "seed": args.seed,
            "vertices_px": m.vertices_px.round(4).tolist(),
            "triangles": m.triangles.tolist(),
            "boundary_count": m.boundary_count,
            "stats": stats,
        }))
        return 0
    print(f"{args.layer}: {stats['vertices']} vertices ({m.boundary_count} on the outline), "
          f"{stats['faces']} faces; coverage {stats['coverage']:.4f} "
          f"({stats['uncovered']} perceptible texels uncovered); "
          f"mesh/box area {stats['mesh_area_over_box']:.3f}, silhouette IoU "
          f"{stats['silhouette_iou']:.3f}" + (f"; overlay {out}" if out else ""))
    return 0
