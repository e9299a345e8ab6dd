"""``bunraku edit``: re-texture layers and keep the rig byte for byte (paper Stage 3)."""

from __future__ import annotations

from pathlib import Path

from bunraku.cli.args import load_bundle
from bunraku.edit import ops
from bunraku.errors import UserError
from bunraku.fsio import check_output


def _check_values(args) -> None:
    """Raise ``UserError`` for a numeric option no edit can use: NaN or infinite (a NaN hue
    would zero the red channel and still verify), or out of range."""
    ops.check_finite(("--hue", args.hue), ("--saturation", args.saturation), ("--value", args.value),
                     ("--tolerance", args.tolerance), ("--skin-tolerance", args.skin_tolerance))
    if args.skin_tolerance is not None and args.skin_tolerance < 0:
        raise UserError("--skin-tolerance: must be >= 0 (a CIELAB Delta E)")
    if args.preview:
        from bunraku.render.gl import MAX_SIDE

        # the renderer's own limit, checked before the bundle is written rather than after
        if not 1 <= args.preview_size <= MAX_SIDE:
            raise UserError(f"--preview-size {args.preview_size}: must be between 1 and {MAX_SIDE}")
    if args.steps is not None and args.steps < 1:
        raise UserError(f"--steps {args.steps}: must be at least 1")


def _operation(args) -> str:
    chosen = [name for name, on in (
        ("hsv", any(v is not None for v in (args.hue, args.saturation, args.value))),
        ("map", args.map_color is not None),
        ("replace", args.replace is not None),
        ("prompt", args.prompt is not None),
    ) if on]
    if len(chosen) != 1:
        raise UserError(
            "bunraku edit: give exactly one edit: --hue/--saturation/--value, --map-color, --replace or --prompt"
            + (f" (got {', '.join(chosen)})" if chosen else "")
        )
    if args.fit and chosen[0] != "replace":
        raise UserError("--fit: only applies to --replace")
    if args.tolerance is not None and chosen[0] != "map":
        raise UserError("--tolerance: only applies to --map-color")
    if (args.weights is None) != (chosen[0] != "prompt"):
        raise UserError("--prompt and --weights go together (the weights folder of Qwen-Image-Edit)")
    return chosen[0]


def _edit_fn(args, op: str):
    """A function (h, w, 4) uint8 RGBA -> (h, w, 3) uint8 edited RGB for the chosen edit."""
    if op == "hsv":
        hue = args.hue or 0.0
        sat = 1.0 if args.saturation is None else args.saturation
        val = 1.0 if args.value is None else args.value
        return lambda t: ops.hsv_shift(t[..., :3], hue, sat, val)
    if op == "map":
        src = ops.parse_color(args.map_color[0], "--map-color FROM")
        dst = ops.parse_color(args.map_color[1], "--map-color TO")
        tol = ops.DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance
        return lambda t: ops.map_color(t[..., :3], src, dst, tol)
    if op == "replace":
        image = ops.load_image_rgb(args.replace)
        return lambda t: ops.replace_rgb(t.shape[:2], image, args.fit, source=f"--replace {args.replace}")
    from bunraku.edit import instruct

    pipe = instruct.load_pipeline(args.weights)
    return lambda t: instruct.edit_rgb(pipe, t, args.prompt, seed=args.seed, steps=args.steps)


def _edit(args) -> int:
    from rich.progress import Progress

    from bunraku.edit.select import select_layers
    from bunraku.edit.write import edited_files, write_verified

    src = Path(args.bundle)
    out = check_output(args.output, args.force, kind="bundle")
    if out.resolve() == src.resolve():
        raise UserError(f"{out}: the output must not be the source bundle")
    if args.preview:
        if Path(args.preview).suffix.lower() != ".png":
            raise UserError(f"--preview {args.preview}: the contact sheet is written as .png")
        check_output(args.preview, args.force)
    _check_values(args)
    op = _operation(args)
    rig = load_bundle(src)
    picked = select_layers(rig, args.layer, where=str(src))
    skin = ops.skin_model(rig, args.skin_tolerance) if args.protect_skin else None
    fn = _edit_fn(args, op)

    textures, protected = {}, 0
    with Progress(transient=True) as bar:
        task = bar.add_task("edit", total=len(picked))
        for i in picked:
            orig = rig.layers[i].texture
            mask = ops.skin_mask(orig[..., :3], skin) & (orig[..., 3] > 0) if skin is not None else None
            protected += 0 if mask is None else int(mask.sum())
            new = ops.finish(orig, fn(orig), mask)
            if new.tobytes() != orig.tobytes():
                textures[i] = new
            bar.advance(task)
    if op == "map" and not textures:
        raise UserError(f"--map-color {args.map_color[0]}: no visible pixel of the selected layers lies within "
                        f"tolerance {ops.DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance:g} of this colour")

    files = edited_files(src, rig, textures)
    report = write_verified(src, files, out, {rig.layers[i].id for i in picked}, overwrite=args.force, source_rig=rig)
    ids = [rig.layers[i].id for i in sorted(textures)]
    names = ", ".join(ids[:8]) + (f" and {len(ids) - 8} more" if len(ids) > 8 else "") if ids else "none"
    print(f"edited {len(textures)} of {len(picked)} selected layers ({names})"
          + (f"; {protected} skin pixels protected" if skin is not None else ""))
    print(report.summary())
    print(f"wrote {out}")
    if args.preview:
        from bunraku.edit.preview import choose_poses, contact_sheet
        from bunraku.render import write_png
        from bunraku.rig import load

        after = load(out)
        sheet = contact_sheet(rig, after, choose_poses(rig, {rig.layers[i].id for i in picked}), args.preview_size)
        write_png(sheet, args.preview, overwrite=args.force)
        print(f"wrote {args.preview} (before/after contact sheet)")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "edit", help="re-texture layers, keeping the rig byte for byte",
        description="Re-texture one or several layers of a bundle (replace, recolour, or an "
        "instruction-guided editor) and write a new bundle whose meshes, tracks and parameters "
        "are verified byte-identical to the source; each edited texture keeps its size and alpha.",
    )
    p.add_argument("bundle", help="source .bunraku bundle")
    p.add_argument("-o", "--output", required=True, help="edited .bunraku bundle to write")
    p.add_argument("--layer", action="append", required=True, metavar="SELECTOR",
                   help="layer id, layer name, or taxonomy class/subclass (e.g. torso/garment); repeatable")
    g = p.add_argument_group("recolour (hue/saturation/value)")
    g.add_argument("--hue", type=float, default=None, help="hue rotation in degrees (default 0)")
    g.add_argument("--saturation", type=float, default=None, help="saturation factor (default 1 = unchanged)")
    g.add_argument("--value", type=float, default=None, help="value (brightness) factor (default 1 = unchanged)")
    g = p.add_argument_group("map one colour to another")
    g.add_argument("--map-color", nargs=2, metavar=("FROM", "TO"), default=None,
                   help="move the colours near FROM to TO (#RRGGBB or R,G,B), keeping shading")
    g.add_argument("--tolerance", type=float, default=None,
                   help=f"how near FROM a colour must be, as CIELAB Delta E 76 (default {ops.DEFAULT_TOLERANCE:g})")
    g = p.add_argument_group("replace")
    g.add_argument("--replace", metavar="IMAGE", default=None, help="take the RGB from this image")
    g.add_argument("--fit", action="store_true", help="resize IMAGE to the layer (else a size mismatch is an error)")
    g = p.add_argument_group("instruction-guided editor (GPU)")
    g.add_argument("--prompt", default=None, help="edit instruction for Qwen-Image-Edit, e.g. 'make the jacket green'")
    g.add_argument("--weights", default=None, metavar="DIR",
                   help="local diffusers folder of QwenImageEditPlusPipeline weights (never downloaded)")
    g.add_argument("--steps", type=int, default=None, help="denoising steps (default: the pipeline's)")
    g.add_argument("--seed", type=int, default=0, help="random seed of the editor")
    g = p.add_argument_group("skin")
    g.add_argument("--protect-skin", action="store_true",
                   help="keep the pixels coloured like the rig's skin layers unchanged")
    g.add_argument("--skin-tolerance", type=float, default=None,
                   help="skin radius as CIELAB Delta E (default: holds 90%% of the skin layers' pixels)")
    p.add_argument("--preview", metavar="SHEET.png", default=None, help="write a before/after contact sheet")
    p.add_argument("--preview-size", type=int, default=256, help="contact-sheet tile size in pixels")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=_edit)
