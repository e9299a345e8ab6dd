"""Clipping masks (``Layer.masks``, ``Layer.mask_inverted``) end to end: the two renderers
against each other and against Cubism's equation, the bundle (version 3, older versions
read), the importer keeping real models' masks live (and the drawables a key shows), the
.moc3 exporter handing them to the official Core and framework, and the masks a made rig
gets from its classes."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from bunraku.render import render
from bunraku.render.compare import psnr
from bunraku.render.reference import render_reference
from bunraku.rig import Canvas, Layer, Mesh, Rig, load, save
from bunraku.rig.bundle import BundleError
from bunraku.rig.model import RigError, prune_masks, validate


def _square(lid: str, rgba, box, **kw) -> Layer:
    x, y, w, h = box
    tex = np.zeros((h, w, 4), np.uint8)
    tex[...] = rgba
    corners = np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]], np.float64)
    return Layer(lid, lid, "eyes/iris_l", tex, box,
                 Mesh(Canvas(64, 64).to_frame(corners), [[0, 1, 2], [0, 2, 3]], [[0, 0], [1, 0], [1, 1], [0, 1]]),
                 **kw)


def _rig() -> Rig:
    return Rig(Canvas(64, 64), [
        _square("white", (255, 255, 255, 255), (10, 10, 30, 20)),
        _square("hole", (0, 0, 0, 128), (30, 30, 20, 20), opacity=0.0),  # clips, never draws
        _square("iris", (40, 80, 200, 255), (20, 5, 20, 40), masks=("white",)),
        _square("out", (200, 0, 0, 255), (25, 25, 30, 30), masks=("white", "hole"), mask_inverted=True),
    ], [], [], {})


def test_the_renderers_agree_and_clip_as_cubism_does():
    rig = _rig()
    gl, ref = render(rig, size=64), render_reference(rig, size=64)
    assert psnr(gl.astype(float), ref.astype(float), 255.0) >= 45.0
    out = gl.astype(int)
    assert tuple(out[15, 25]) == (40, 80, 200, 255)  # iris inside the white
    assert out[7, 25, 3] == 0  # iris outside the white: clipped away
    # "out" is drawn outside the union 1 - (1 - white)(1 - hole): the hole's half alpha
    # (opacity 0 does not matter to a mask) lets half of it through
    assert abs(out[45, 45, 3] - 127) <= 1 and out[52, 52, 3] == 255
    assert out[27, 27, 3] == 0 or out[27, 27, 2] == 200  # inside the white: the iris, not "out"
    unclipped = render(Rig(rig.canvas, prune_masks([dataclasses.replace(l, masks=(), mask_inverted=False)
                                                    for l in rig.layers]), [], [], {}), size=64)
    assert unclipped[7, 25, 3] == 255


def test_validation_names_the_bad_mask():
    rig = _rig()
    for masks, inverted, says in ((("nope",), False, "no layer 'nope'"), (("iris",), False, "cannot clip itself"),
                                  (("white", "white"), False, "listed twice"), ((), True, "without masks")):
        bad = dataclasses.replace(rig, layers=[*rig.layers[:2], dataclasses.replace(
            rig.layers[2], masks=masks, mask_inverted=inverted), rig.layers[3]])
        with pytest.raises(RigError, match=says):
            validate(bad)
    kept = prune_masks(rig.layers[2:])
    assert kept[0].masks == () and kept[1].masks == () and not kept[1].mask_inverted


def test_the_bundle_keeps_masks_and_reads_version_2(tmp_path, bundle_variant):
    save(_rig(), tmp_path / "b.bunraku")
    back = load(tmp_path / "b.bunraku")
    assert [(l.masks, l.mask_inverted) for l in back.layers] == [
        ((), False), ((), False), (("white",), False), (("white", "hole"), True)]
    doc = json.loads((tmp_path / "b.bunraku" / "rig.json").read_text())
    assert doc["asset"]["version"] == 3

    def variant(name, edit):
        return bundle_variant(tmp_path / "b.bunraku", name, edit)

    def as_v2(d):
        d["asset"]["version"] = 2
        for layer in d["layers"]:
            del layer["masks"], layer["mask_inverted"]

    old = load(variant("v2.bunraku", as_v2))
    assert all(l.masks == () and not l.mask_inverted for l in old.layers)
    for name, edit, says in (
        ("mixed.bunraku", lambda d: (as_v2(d), d["layers"][2].update(masks=["white"])),
         "a version 2 bundle has no layer masks"),
        ("unknown.bunraku", lambda d: d["layers"][2].update(masks=["gone"]), "no layer 'gone'"),
        ("type.bunraku", lambda d: d["layers"][2].update(mask_inverted="yes"), r"layers\[2\]\.mask_inverted"),
    ):
        with pytest.raises(BundleError, match=says) as e:
            load(variant(name, edit))
        assert "\n" not in str(e.value)


def _face_psnr(rig, a, b) -> float:
    """PSNR (dB) of two (H, W, 3) renders of ``rig`` over its face, eye and mouth layers' box."""
    s = a.shape[1] / rig.canvas.width
    boxes = [l.box for l in rig.layers if l.cls.split("/")[0] in ("face", "eyes", "mouth") and l.opacity > 0]
    x0 = max(0, int(min(b[0] for b in boxes) * s))
    y0 = max(0, int(min(b[1] for b in boxes) * s))
    x1 = int(max(b[0] + b[2] for b in boxes) * s)
    y1 = int(max(b[1] + b[3] for b in boxes) * s)
    return psnr(a[y0:y1, x0:x1].astype(float), b[y0:y1, x0:x1].astype(float), 255.0)


def _source_render(source, rig, values):
    from bunraku.corpus.fidelity import over_white, source_composite

    pid = rig.meta["source"]["parameter_ids"]
    img = source_composite(source, (rig.canvas.width, rig.canvas.height), {pid[k]: v for k, v in values.items()})
    return np.rint(over_white(img) * 255.0)


def test_a_real_models_eyes_close_under_live_masks(samples_dir):
    """Haru's irises and highlights are clipped to her eye whites. Baked at rest (as the
    importer did before), the iris showed over the shut lid: the face was 20.3 dB from the
    source at EyeOpen 0. Live, it is as close shut as open (measured 32.4 / 31.8 dB at
    512 px); stripping the masks loses it again."""
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig

    (model,) = find_models(samples_dir / "Haru")
    source = load_source(model)
    rig, _ = to_rig(source, max_size=512)
    clipped = [l for l in rig.layers if l.masks]
    assert len(clipped) >= 8 and any(rig.layer(m).opacity == 0 for l in clipped for m in l.masks)
    shut = {"ParamEyeLOpen": 0.0, "ParamEyeROpen": 0.0}
    stripped = dataclasses.replace(rig, layers=[dataclasses.replace(l, masks=(), mask_inverted=False)
                                                for l in rig.layers])
    dbs = {}
    for name, values in (("rest", {}), ("shut", shut)):
        truth = _source_render(source, rig, values)
        dbs[name] = _face_psnr(rig, render(rig, values, background=(255, 255, 255))[..., :3], truth)
        dbs[name + " stripped"] = _face_psnr(rig, render(stripped, values, background=(255, 255, 255))[..., :3], truth)
    assert dbs["rest"] >= 30.0 and dbs["shut"] >= 30.0, dbs
    assert dbs["shut"] > dbs["shut stripped"] + 5.0, dbs
    # the NumPy reference clips the same way
    ref = render_reference(rig, shut, size=128)
    assert psnr(render(rig, shut, size=128).astype(float), ref.astype(float), 255.0) >= 40.0


def test_a_drawable_a_key_shows_is_kept_hidden_at_rest(samples_dir):
    """nito shuts an eye by showing a line drawn as its own mesh (collapsed at rest):
    it is kept at opacity 0, its texture drawn where the key shows it, so the blink
    draws (dropped, as before, the eye simply vanished: 21.7 dB, now 33 dB)."""
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig

    (model,) = [m for m in find_models(samples_dir / "nito") if m.name == "nito.model3.json"]
    source = load_source(model)
    rig, rep = to_rig(source, max_size=512)
    hidden = [l for l in rig.layers if l.opacity == 0 and l.texture[..., 3].max() > 0]
    assert hidden and any("kept at opacity 0" in n for n in rep.notes)
    values = {"ParamEyeLOpen": 0.0}
    truth = _source_render(source, rig, values)
    assert _face_psnr(rig, render(rig, values, background=(255, 255, 255))[..., :3], truth) >= 30.0
    rest = render(rig, background=(255, 255, 255))[..., :3]
    assert _face_psnr(rig, rest, _source_render(source, rig, {})) >= 30.0


def test_the_moc3_carries_masks_to_the_core_and_the_framework(samples_dir, tmp_path):
    """Mao exported: the official Core reads every mesh's masks and inverted flag as the
    rig has them; the official framework draws the export like the source model, shut
    eyes included (face PSNR, 512 px: 33.8 / 34.2 dB at rest / shut measured)."""
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.cubism.official_render import OfficialRendererUnavailable, render_official
    from bunraku.export.cubism import export_cubism

    (model,) = find_models(samples_dir / "Mao")
    rig, _ = to_rig(load_source(model))
    res = export_cubism(rig, tmp_path / "mao")
    back = load_source(tmp_path / "mao" / res.model3)
    index = {l.id: i for i, l in enumerate(rig.layers)}
    assert [list(d.masks) for d in back.drawables] == [[index[m] for m in l.masks] for l in rig.layers]
    assert [bool(d.inverted_mask) for d in back.drawables] == [l.mask_inverted for l in rig.layers]
    assert sum(l.mask_inverted for l in rig.layers) == 5

    def over_white(x):
        a = x[..., 3:4].astype(float) / 255
        return x[..., :3] * a + 255 * (1 - a)

    pid = rig.meta["source"]["parameter_ids"]
    ours = [{}, {"ParamEyeLOpen": 0.0, "ParamEyeROpen": 0.0}]
    size = (512, round(512 * rig.canvas.height / rig.canvas.width))
    try:
        src = render_official(model, [{pid[k]: v for k, v in p.items()} for p in ours], size)
        exp = render_official(tmp_path / "mao" / res.model3, ours, size)
    except OfficialRendererUnavailable as e:
        pytest.skip(f"official Cubism renderer unavailable here: {e}")
    for a, b in zip(src, exp):
        assert _face_psnr(rig, over_white(b), over_white(a)) >= 30.0


def test_a_made_rig_clips_each_iris_to_its_eye_white():
    from bunraku.animate.clipping import MAX_LOST, with_eye_masks
    from bunraku.example import example_psd_path
    from bunraku.pipeline import prepare
    from bunraku.recognize import label_rig

    rig, _ = label_rig(prepare(example_psd_path()).rig, "names")
    assert [l.masks for l in rig.layers if l.cls.startswith("eyes/iris")] == [(rig.layers[i - 1].id,) for i, l in
                                                                             enumerate(rig.layers)
                                                                             if l.cls.startswith("eyes/iris")]
    # as a PSD without clipping groups would come in
    rig = dataclasses.replace(rig, layers=[dataclasses.replace(l, masks=()) for l in rig.layers])
    clipped, notes = with_eye_masks(rig)
    by_cls = {l.cls: l for l in clipped.layers}
    for side in "lr":
        assert by_cls[f"eyes/iris_{side}"].masks == (by_cls[f"eyes/white_{side}"].id,)
    assert notes == []
    # the clip leaves the rest pose as it was
    a, b = render(rig, size=256).astype(float), render(clipped, size=256).astype(float)
    assert psnr(a, b, 255.0) >= 45.0
    # an iris drawn past its white is left alone, and said so
    moved = [dataclasses.replace(l, box=(l.box[0] + 40, *l.box[1:])) if l.cls == "eyes/iris_l" else l
             for l in rig.layers]
    again, notes = with_eye_masks(dataclasses.replace(rig, layers=moved))
    assert [l.masks for l in again.layers if l.cls == "eyes/iris_l"] == [()]
    assert len(notes) == 1 and "outside the eye white" in notes[0]
    assert MAX_LOST < 0.1
    # a rig whose input brought masks keeps them as they are
    assert with_eye_masks(clipped) == (clipped, [])


def test_a_psd_clipping_group_comes_back_as_a_clipped_layer(tmp_path):
    """An iris clipped to its eye white, exported to PSD (Photoshop's clipping flag) and
    read back: still its own layer, clipped to the white, so it can move and hide."""
    from bunraku.decompose.psd import load_psd
    from bunraku.export.psd import export_psd
    from bunraku.pipeline import rig_from_stack

    rig = Rig(Canvas(64, 64), [
        dataclasses.replace(_square("white", (255, 255, 255, 255), (10, 10, 30, 20)), name="eye white L",
                            cls="eyes/white_l"),
        dataclasses.replace(_square("iris", (40, 80, 200, 255), (20, 5, 20, 40), masks=("white",)),
                            name="iris L"),
        dataclasses.replace(_square("shade", (0, 0, 0, 60), (15, 12, 10, 10), masks=("white",)),
                            name="layer 7"),
    ], [], [], {})
    stack = load_psd(export_psd(rig, tmp_path / "eye.psd"))
    assert [(sl.name, sl.cls, sl.masks) for sl in stack.layers] == [
        ("eye white L", "eyes/white_l", ()), ("iris L", "eyes/iris_l", (0,)),
        ("layer 7", "eyes/white_l", (0,))]  # a clipped layer named nothing takes its base's class
    # the iris's pixels come back whole, not cut to the white: the clip does the cutting
    assert int((stack.layers[1].texture[..., 3] == 255).sum()) == 20 * 40
    made, _, _ = rig_from_stack(stack)
    assert [l.masks for l in made.layers] == [(), (made.layers[0].id,), (made.layers[0].id,)]
    # drawn as the rig it came from, up to the meshes made from alpha at the edges (an
    # unclipped iris would show above and below the white)
    loose = Rig(made.canvas, prune_masks([dataclasses.replace(l, masks=()) for l in made.layers]), [], [], {})
    a = render(rig, size=64).astype(float)
    clipped, unclipped = psnr(a, render(made, size=64).astype(float), 255.0), psnr(a, render(loose, size=64), 255.0)
    assert clipped > unclipped + 5.0, (clipped, unclipped)


def test_an_iris_with_no_eye_white_is_said_so():
    from bunraku.animate.clipping import with_eye_masks

    rig = Rig(Canvas(64, 64), [_square("iris", (40, 80, 200, 255), (20, 5, 20, 40), )], [], [], {})
    out, notes = with_eye_masks(rig)
    assert out.layers[0].masks == () and len(notes) == 1 and "no eye white" in notes[0]


def test_teeth_and_tongue_clip_to_the_mouth_interior():
    from bunraku.animate.clipping import with_made_masks, with_mouth_masks

    inner = dataclasses.replace(_square("inner", (120, 30, 40, 255), (10, 10, 30, 16)), name="mouth interior",
                                cls="mouth/inner")
    teeth = dataclasses.replace(_square("teeth", (250, 250, 250, 255), (12, 10, 26, 5)), name="teeth",
                                cls="mouth/inner")
    tongue = dataclasses.replace(_square("tongue", (230, 90, 110, 255), (16, 16, 20, 8)), name="tongue",
                                 cls="mouth/inner")
    rig = Rig(Canvas(64, 64), [inner, teeth, tongue], [], [], {})
    out, notes = with_mouth_masks(rig)
    assert [l.masks for l in out.layers] == [(), ("inner",), ("inner",)]
    assert notes == []
    # a tongue hanging out of the mouth is left alone, and said so
    out_tongue = dataclasses.replace(tongue, box=(16, 22, 20, 30), texture=np.full((30, 20, 4), 200, np.uint8))
    out, notes = with_mouth_masks(dataclasses.replace(rig, layers=[inner, teeth, out_tongue]))
    assert [l.masks for l in out.layers] == [(), ("inner",), ()]
    assert len(notes) == 1 and "outside the mouth's interior" in notes[0]
    # both kinds at once; a rig that brought masks keeps its own
    white = dataclasses.replace(_square("white", (255, 255, 255, 255), (40, 10, 20, 12)), cls="eyes/white_l")
    iris = dataclasses.replace(_square("iris", (40, 80, 200, 255), (45, 12, 8, 8)), cls="eyes/iris_l")
    both, notes = with_made_masks(Rig(Canvas(64, 64), [inner, teeth, tongue, white, iris], [], [], {}))
    assert [l.masks for l in both.layers] == [(), ("inner",), ("inner",), (), ("white",)]
    assert with_made_masks(both) == (both, [])
