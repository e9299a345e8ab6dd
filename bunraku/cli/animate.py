"""``bunraku animate`` (Stage 2 on a bundle or layered input) and ``bunraku rig`` (the
main job: mesh + animate + a preview loop + an export), over ``bunraku.pipeline``."""

from __future__ import annotations

from bunraku.errors import OutputExistsError
from bunraku.export import FORMATS as EXPORT_FORMATS
from bunraku.fsio import check_output
from bunraku.pipeline import BLINK_DEFAULT, BLINKS, animate_to_bundle, export_dir_for, write_preview


def _animate(args) -> int:
    rig, notes = animate_to_bundle(args.input, args.output, args.checkpoint, args.keep_mesh, args.force, args.bf16,
                                   labels=args.labels, blink=args.blink, sway=not args.no_sway)
    for n in notes:
        print(f"note: {n}")
    moving = len({t.layer for t in rig.tracks})
    print(f"wrote {args.output} ({len(rig.layers)} layers, {moving} animated, "
          f"{len({t.parameter for t in rig.tracks})} parameters)")
    return 0


def _rig(args) -> int:
    from tqdm import tqdm

    from bunraku.cli.export import run_export
    from bunraku.rig.bundle import load

    if args.preview:
        check_output(args.preview, args.force)
    export_dir = export_dir_for(args.output, args.export) if args.export else None
    if export_dir is not None:
        if args.export == "cubism":
            check_output(export_dir, args.force, kind="cubism")
        elif export_dir.exists() and not args.force:
            raise OutputExistsError(export_dir)
    rig, notes = animate_to_bundle(args.input, args.output, args.checkpoint, False, args.force, args.bf16,
                                   labels=args.labels, blink=args.blink, sway=not args.no_sway)
    for n in notes:
        print(f"note: {n}")
    print(f"wrote {args.output} ({len(rig.layers)} layers, {len(rig.tracks)} tracks)")
    if args.preview:
        n = write_preview(rig, args.preview, args.size, overwrite=args.force,
                          progress=lambda it: tqdm(it, desc="preview", unit="frame"))
        print(f"wrote {args.preview} ({n} frames)")
    if export_dir is not None:
        # the export reads the bundle as written, as `bunraku export` would
        run_export(load(args.output), str(args.output), args.export, export_dir, force=args.force)
    return 0


def _common(p) -> None:
    p.add_argument("-o", "--output", required=True, help="output .bunraku bundle directory")
    p.add_argument("--checkpoint", default=None,
                   help="Stage 2 checkpoint directory (default: the one shipped with bunraku)")
    p.add_argument("--bf16", action="store_true",
                   help="run the forward passes under bfloat16 autocast (faster on CPUs with bf16 units)")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.add_argument("--labels", choices=("auto", "names", "pixels"), default="auto",
                   help="where each layer's part comes from: its name where it parses and its pixels "
                   "otherwise, or the pixels everywhere when the stack's names contradict them (auto, the "
                   "default); names only; pixels only")
    p.add_argument("--blink", choices=BLINKS, default=BLINK_DEFAULT,
                   help="how the eyes shut: from each eye's own white, iris and lash layers (geometric: "
                   "the lid comes down onto the lower lid, the white and iris vanish under it) or as the "
                   f"Stage 2 model predicts (model); default {BLINK_DEFAULT}")
    p.add_argument("--no-sway", action="store_true",
                   help="no hair sway parameters (by default every hair layer gets ParamHairFront/Side/Back "
                   "tracks, bending about its root, for a runtime's physics to drive)")


def register(sub) -> None:
    p = sub.add_parser(
        "animate", help="predict the keypose tracks of a character (Stage 2)",
        description="Predict every layer's vertex offsets at every keypose of the checkpoint's "
        "parameters in one forward pass per keypose. INPUT: a .bunraku bundle (meshes rebuilt "
        "from alpha unless --keep-mesh), a layered .psd or a folder of ordered PNGs.")
    p.add_argument("input", help="bundle, .psd or PNG folder")
    _common(p)
    p.add_argument("--keep-mesh", action="store_true",
                   help="keep a bundle's own meshes (and its tracks of parameters the model does not predict)")
    p.set_defaults(func=_animate)

    p = sub.add_parser(
        "rig", help="the main job: illustration, PSD or PNG folder -> animated bundle (+ preview, export)",
        description="End to end for layered input: mesh every layer from alpha, predict the "
        "keypose tracks, write the bundle and optionally a preview loop of the main parameters "
        "and an export. A flat image goes through Stage 1 (bunraku decompose) first.")
    p.add_argument("input", help="a flat image (.png, .jpg ...), a layered .psd, a folder of PNGs or a bundle")
    _common(p)
    p.add_argument("--preview", default=None, help="also write a preview loop (.mp4, .webm, .gif ...)")
    p.add_argument("--size", type=int, default=512, help="preview longest side in pixels (default 512)")
    p.add_argument("--export", choices=EXPORT_FORMATS, default=None,
                   help="also export the rig (to OUT-<format>/ beside the bundle), e.g. --export cubism")
    p.set_defaults(func=_rig)
