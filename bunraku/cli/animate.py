"""``bunraku animate`` (Stage 2 on a bundle or layered input) and ``bunraku rig`` (the
end-to-end command for layered input: mesh + animate + a preview loop)."""

from __future__ import annotations

import time
from pathlib import Path

from bunraku.cliutil import check_output
from bunraku.errors import UserError
from bunraku.export.commands import FORMATS as EXPORT_FORMATS
from bunraku.rig.model import Canvas, Layer, Rig, validate

#: Vertex budget of a generated layer mesh: the paper's 110 target vertices a layer.
MESH_BUDGET = 110
#: Parameters swept one after another in the preview loop (those of the rig that exist).
PREVIEW_PARAMS = ("ParamAngleX", "ParamAngleY", "ParamAngleZ", "ParamBodyAngleZ",
                  "ParamEyeLOpen", "ParamMouthOpenY")


def _is_bundle(p: Path) -> bool:
    return p.is_dir() and (p / "rig.json").is_file()


def rig_from_stack(stack, seed: int = 0) -> tuple[Rig, set[str], list[str]]:
    """A track-less Rig with generated meshes from a LayerStack; the ids of its static
    layers; notes for the user (the stack's own, plus layers dropped for having no
    content above the mesh threshold)."""
    from bunraku.mesh.alpha import layer_mesh

    canvas = Canvas(stack.width, stack.height)
    layers, static, notes = [], set(), list(stack.notes)
    for i, sl in enumerate(stack.layers):
        mesh = layer_mesh(sl.texture, sl.box, canvas, budget=MESH_BUDGET, seed=seed + i)
        if mesh.vertex_count == 0:
            notes.append(f"layer {sl.name!r}: no visible content, left out")
            continue
        lid = f"L{len(layers):03d}"
        layers.append(Layer(lid, sl.name, sl.cls, sl.texture, sl.box, mesh, part=sl.part))
        if sl.static:
            static.add(lid)
    if not layers:
        raise UserError(f"{stack.source or 'input'}: no layer has visible content")
    rig = Rig(canvas, layers, [], [], {"source": stack.source, "tool": "bunraku animate"})
    return rig, static, notes


def remesh(rig: Rig, seed: int = 0) -> Rig:
    """The rig's layers with generated meshes (its tracks no longer apply: dropped)."""
    from bunraku.mesh.alpha import layer_mesh

    layers = []
    for i, l in enumerate(rig.layers):
        mesh = layer_mesh(l.texture, l.box, rig.canvas, budget=MESH_BUDGET, seed=seed + i)
        if mesh.vertex_count:
            layers.append(Layer(l.id, l.name, l.cls, l.texture, l.box, mesh, l.opacity, l.part))
    return Rig(rig.canvas, layers, list(rig.parameters), [], dict(rig.meta))


def load_input(path: str | Path, keep_mesh: bool) -> tuple[Rig, set[str], list[str], bool]:
    """INPUT -> (rig, static layer ids, notes, whether its meshes are the input's own).
    A bundle keeps its meshes with ``keep_mesh``; layered input is meshed from alpha; a
    flat image goes through Stage 1 when it is available."""
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such file or folder")
    if _is_bundle(p):
        from bunraku.rig.bundle import load

        rig = load(p)
        if keep_mesh:
            return rig, set(), [], True
        return remesh(rig), set(), [], False
    if keep_mesh:
        raise UserError(f"{p}: --keep-mesh needs a .bunraku bundle as input")
    from bunraku.decompose.load import is_layered_input, load_layer_stack

    if is_layered_input(p):
        stack = load_layer_stack(p)
    else:
        import bunraku.decompose as dec

        decompose_image = getattr(dec, "decompose_image", None)
        if decompose_image is None:
            raise UserError(f"{p}: a flat image needs Stage 1 (layer decomposition), which is not available")
        stack = decompose_image(p)
    rig, static, notes = rig_from_stack(stack)
    return rig, static, notes, False


def run_animate(input_path, output, checkpoint=None, keep_mesh=False, force=False, bf16=False,
                timings: dict | None = None) -> Rig:
    from bunraku.animate.checkpoint import load as load_ckpt
    from bunraku.animate.infer import animate_rig
    from bunraku.rig.bundle import save

    out = check_output(output, force)
    t0 = time.perf_counter()
    rig, static, notes, own_mesh = load_input(input_path, keep_mesh)
    t1 = time.perf_counter()
    ckpt = load_ckpt(checkpoint)
    inner: dict = {}
    animated = animate_rig(rig, ckpt, static, keep_tracks=own_mesh, bf16=bf16, timings=inner)
    validate(animated)
    t2 = time.perf_counter()
    save(animated, out, overwrite=force)
    t3 = time.perf_counter()
    for n in notes:
        print(f"note: {n}")
    if timings is not None:
        timings.update(load_and_mesh=t1 - t0, **inner, write=t3 - t2)
    return animated


def _animate(args) -> int:
    rig = run_animate(args.input, args.output, args.checkpoint, args.keep_mesh, args.force, args.bf16)
    moving = len({t.layer for t in rig.tracks})
    print(f"wrote {args.output} ({len(rig.layers)} layers, {moving} animated, "
          f"{len({t.parameter for t in rig.tracks})} parameters)")
    return 0


def preview_values(rig: Rig, frames_per_param: int = 24) -> list[dict[str, float]]:
    """One loop per preview parameter present in the rig, one after another."""
    from bunraku.render.loop import loop_values

    ids = {p.id for p in rig.parameters}
    moved = {t.parameter for t in rig.tracks}
    out = []
    for pid in PREVIEW_PARAMS:
        if pid in ids and pid in moved:
            out += loop_values(rig, pid, frames_per_param)
    return out


def _rig(args) -> int:
    from tqdm import tqdm

    from bunraku.render.loop import render_frames
    from bunraku.render.video import write_animation

    if args.preview:
        check_output(args.preview, args.force)
    export_dir = None
    if args.export:
        out = Path(args.output)
        export_dir = out.with_name(f"{out.name.removesuffix('.bunraku')}-{args.export}")
        if export_dir.exists() and not args.force:
            raise UserError(f"{export_dir}: already exists (pass --force to replace it)")
    rig = run_animate(args.input, args.output, args.checkpoint, False, args.force, args.bf16)
    print(f"wrote {args.output} ({len(rig.layers)} layers, {len(rig.tracks)} tracks)")
    if args.preview:
        vals = preview_values(rig)
        if not vals:
            raise UserError(f"{args.output}: nothing moves, so there is no preview to render")
        frames = render_frames(rig, vals, args.size, progress=lambda it: tqdm(it, desc="preview", unit="frame"))
        write_animation(frames, args.preview)
        print(f"wrote {args.preview} ({len(frames)} frames)")
    if export_dir is not None:
        from bunraku.cli import main as cli

        rc = cli(["export", str(args.output), "--to", args.export, "-o", str(export_dir)]
                 + (["--force"] if args.force else []))
        if rc:
            return rc
    return 0


def _common(p) -> None:
    p.add_argument("-o", "--output", required=True, help="output .bunraku bundle directory")
    p.add_argument("--checkpoint", default=None,
                   help="Stage 2 checkpoint directory (default: the one shipped with bunraku)")
    p.add_argument("--bf16", action="store_true",
                   help="run the forward passes under bfloat16 autocast (faster on CPUs with bf16 units)")
    p.add_argument("--force", action="store_true", help="replace an existing output")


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
