"""The main job as library calls, shared by the CLI, the demo and the benchmarks:

    prepared = prepare("drawing.psd")        # layers + generated meshes
    rig = animate(prepared)                  # + keypose tracks (Stage 2)
    bunraku.rig.save(rig, "out.bunraku")
    write_preview(rig, "out.mp4")
    bunraku.export.export(rig, "cubism", export_dir_for("out.bunraku", "cubism"), name="out")

A flat image goes through Stage 1 first; a layered PSD or a folder of PNGs is meshed
from alpha; a bundle keeps its meshes with ``keep_mesh``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

from bunraku.errors import UserError
from bunraku.fsio import check_output
from bunraku.rig.model import Canvas, Layer, Rig, prune_masks, validate

#: Vertex budget of a generated layer mesh: the paper's 110 target vertices a layer.
MESH_BUDGET = 110
#: Parameters swept one after another in the preview loop (those of the rig that exist).
PREVIEW_PARAMS = ("ParamAngleX", "ParamAngleY", "ParamAngleZ", "ParamBodyAngleZ",
                  "ParamEyeLOpen", "ParamEyeBallX", "ParamMouthOpenY")
#: How the eyes shut (``animate(blink=...)``) and the default: chosen by the pixel score
#: of the blink on characters never trained on (docs/stage2.md, Blink).
BLINKS = ("geometric", "model")
BLINK_DEFAULT = "geometric"


@dataclass
class Prepared:
    """A track-less (or, with ``own_mesh``, the input's own) rig ready for Stage 2.
    ``static``: ids of layers that must not move (the background); ``notes``: messages
    for the user; ``own_mesh``: the meshes (and tracks) are the input's, not generated."""

    rig: Rig
    static: set[str] = field(default_factory=set)
    notes: list[str] = field(default_factory=list)
    own_mesh: bool = False
    #: the layers are Stage 1's (``LayerStack.decomposed``), not drawn apart by an artist
    stage1: bool = False


def _is_bundle(p: Path) -> bool:
    return p.is_dir() and (p / "rig.json").is_file()


def rig_from_stack(stack, seed: int = 0) -> tuple[Rig, set[str], list[str]]:
    """A track-less Rig with generated meshes from a LayerStack; the ids of its static
    layers; notes for the user (the stack's own, plus layers dropped for having no
    content above the mesh threshold)."""
    from bunraku.mesh.alpha import layer_mesh

    canvas = Canvas(stack.width, stack.height)
    layers, static, notes = [], set(), list(stack.notes)
    lid_of: dict[int, str] = {}
    for i, sl in enumerate(stack.layers):
        mesh = layer_mesh(sl.texture, sl.box, canvas, budget=MESH_BUDGET, seed=seed + i)
        if mesh.vertex_count == 0:
            notes.append(f"layer {sl.name!r}: no visible content, left out")
            continue
        lid = lid_of[i] = f"L{len(layers):03d}"
        masks = tuple(lid_of[j] for j in sl.masks if j in lid_of)
        layers.append(Layer(lid, sl.name, sl.cls, sl.texture, sl.box, mesh, part=sl.part, blend=sl.blend,
                            masks=masks))
        if sl.static:
            static.add(lid)
    if not layers:
        raise UserError(f"{stack.source or 'input'}: no layer has visible content")
    rig = Rig(canvas, layers, [], [], {"source": stack.source, "tool": "bunraku animate"})
    return rig, static, notes


def remesh(rig: Rig, seed: int = 0) -> Rig:
    """The rig's layers with generated meshes (its tracks no longer apply: dropped; a
    layer left with no mesh is left out, and so are the masks that named it)."""
    from bunraku.mesh.alpha import layer_mesh

    layers = []
    for i, l in enumerate(rig.layers):
        mesh = layer_mesh(l.texture, l.box, rig.canvas, budget=MESH_BUDGET, seed=seed + i)
        if mesh.vertex_count:
            layers.append(dataclasses.replace(l, mesh=mesh))
    return Rig(rig.canvas, prune_masks(layers), list(rig.parameters), [], dict(rig.meta))


def prepare(path: str | Path, keep_mesh: bool = False) -> Prepared:
    """INPUT (a bundle, a layered .psd, a folder of PNGs or a flat image) -> the rig
    Stage 2 animates. A bundle keeps its meshes with ``keep_mesh``; layered input is
    meshed from alpha; a flat image goes through Stage 1."""
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such file or folder")
    if _is_bundle(p):
        from bunraku.rig.bundle import load

        rig = load(p)
        if keep_mesh:
            return Prepared(rig, own_mesh=True)
        return Prepared(remesh(rig))
    if keep_mesh:
        raise UserError(f"{p}: --keep-mesh needs a .bunraku bundle as input")
    from bunraku.decompose.load import is_layered_input, load_layer_stack

    if is_layered_input(p):
        stack = load_layer_stack(p)
    else:
        from bunraku.decompose import decompose_image

        stack = decompose_image(p)
    rig, static, notes = rig_from_stack(stack)
    return Prepared(rig, static, notes, stage1=stack.decomposed)


def animate(prepared: Prepared, checkpoint: str | Path | None = None, bf16: bool = False,
            timings: dict | None = None, labels: str = "auto", blink: str = BLINK_DEFAULT,
            sway: bool = True) -> Rig:
    """Stage 2: the prepared rig, its layers labelled (``labels``: ``auto``, ``names`` or
    ``pixels``, ``bunraku.recognize.label_rig``), with the checkpoint's keypose tracks
    (default: the shipped checkpoint). ``blink``: ``geometric`` shuts each eye from its
    own white, iris and lash layers (``bunraku.animate.closure``), ``model`` leaves the
    blink to the checkpoint. ``sway``: hair layers get ParamHairFront/Side/Back tracks for
    a runtime's physics (``bunraku.animate.sway``). Gaze, brows, breath and body lean are
    built from the layers' classes (``bunraku.animate.structural``) where the rig has no
    tracks for them. On Stage 1 layers the face's features follow the face skin on head
    turns (``bunraku.animate.follow``). ``timings`` (if given) receives seconds per phase."""
    if blink not in BLINKS:
        raise UserError(f"--blink {blink}: one of {', '.join(BLINKS)}")
    from bunraku.animate.checkpoint import load as load_ckpt
    from bunraku.animate.infer import animate_rig
    from bunraku.recognize import label_rig

    ckpt = load_ckpt(checkpoint)
    t0 = time.perf_counter()
    labelled, _ = label_rig(prepared.rig, labels, skip=prepared.static)
    if not prepared.own_mesh:
        from bunraku.animate.clipping import with_made_masks

        labelled, clip_notes = with_made_masks(labelled)
        prepared.notes.extend(clip_notes)
    t1 = time.perf_counter()
    inner: dict = {"labels": t1 - t0}
    rig = animate_rig(labelled, ckpt, prepared.static, keep_tracks=prepared.own_mesh, bf16=bf16,
                      timings=inner, eye_closure=blink == "geometric", follow_face=prepared.stage1)
    if sway:
        from bunraku.animate.sway import with_hair_sway

        rig = with_hair_sway(rig, prepared.static)
    from bunraku.animate.structural import with_structural_keyposes

    rig = with_structural_keyposes(rig, prepared.static)
    validate(rig)
    if timings is not None:
        timings.update(inner)
    return rig


def animate_to_bundle(input_path: str | Path, output: str | Path, checkpoint: str | Path | None = None,
                      keep_mesh: bool = False, force: bool = False, bf16: bool = False,
                      timings: dict | None = None, labels: str = "auto",
                      blink: str = BLINK_DEFAULT, sway: bool = True) -> tuple[Rig, list[str]]:
    """prepare + animate (``labels``, ``blink``, ``sway``: see ``animate``) + save the bundle at ``output``;
    returns the rig and the notes for the user. ``timings`` (if given) receives seconds
    per phase."""
    from bunraku.rig.bundle import save

    out = check_output(output, force, kind="bundle")
    t0 = time.perf_counter()
    prepared = prepare(input_path, keep_mesh)
    t1 = time.perf_counter()
    inner: dict = {}
    rig = animate(prepared, checkpoint, bf16, inner, labels, blink, sway)
    t2 = time.perf_counter()
    save(rig, out, overwrite=force)
    t3 = time.perf_counter()
    if timings is not None:
        timings.update(load_and_mesh=t1 - t0, **inner, write=t3 - t2)
    return rig, prepared.notes


def preview_values(rig: Rig, frames_per_param: int = 24) -> list[dict[str, float]]:
    """One loop per preview parameter the rig moves, one after another; then, for a rig
    with hair sway, a head turn to the right held for 1.5 s and back, the hair following
    its pendulum (``bunraku.animate.sway.pendulum_sway``, at the preview's 24 fps)."""
    import numpy as np

    from bunraku.animate.sway import PENDULUM_HZ, pendulum_sway
    from bunraku.render.loop import loop_values

    ids = {p.id for p in rig.parameters}
    moved = {t.parameter for t in rig.tracks}
    out = []
    for pid in PREVIEW_PARAMS:
        if pid in ids and pid in moved:
            out += loop_values(rig, pid, frames_per_param)
    sway = tuple(p for p in PENDULUM_HZ if p in ids and p in moved)
    if sway and "ParamAngleX" in ids:
        turn = np.concatenate([np.linspace(0.0, 1.0, 4), np.ones(36), np.linspace(1.0, 0.0, 4), np.zeros(36)])
        swing = pendulum_sway(turn, 24.0, sway)
        base = {p.id: p.default for p in rig.parameters}
        ax = rig.parameter("ParamAngleX")
        for f, h in enumerate(turn):
            v = {**base, "ParamAngleX": float(ax.towards(h))}
            v.update({pid: float(rig.parameter(pid).towards(swing[pid][f])) for pid in sway})
            out.append(v)
    return out


def write_preview(rig: Rig, path: str | Path, size: int = 512, overwrite: bool = False,
                  progress=None) -> int:
    """Render the preview loop of ``rig`` to ``path`` (format by extension); returns the
    number of frames. ``progress``: wraps the frame iterator (e.g. tqdm)."""
    from bunraku.render.loop import render_frames
    from bunraku.render.video import write_animation

    vals = preview_values(rig)
    if not vals:
        raise UserError(f"{path}: nothing moves, so there is no preview to render")
    frames = render_frames(rig, vals, size, progress=progress)
    write_animation(frames, path, overwrite=overwrite)
    return len(frames)


def export_dir_for(bundle: str | Path, fmt: str) -> Path:
    """Where ``rig --export FMT`` writes: ``NAME-FMT/`` beside ``NAME.bunraku``."""
    out = Path(bundle)
    return out.with_name(f"{out.name.removesuffix('.bunraku')}-{fmt}")
