"""Layer blend modes (``Layer.blend``: normal, additive, multiply) end to end: the two
renderers against each other, the bundle format (version 2, and version 1 bundles whose
importer kept the modes in ``meta.blend_modes``), the importer, and the exports, down to
the official Cubism framework drawing a real sample model's multiply layers."""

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


def _square(lid: str, rgba, box, blend: str) -> Layer:
    x, y, w, h = box
    tex = np.zeros((h, w, 4), np.uint8)
    tex[...] = rgba
    canvas = Canvas(64, 64)
    corners = np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]], np.float64)
    return Layer(lid, lid, "torso/garment", tex, box,
                 Mesh(canvas.to_frame(corners), [[0, 1, 2], [0, 2, 3]], [[0, 0], [1, 0], [1, 1], [0, 1]]),
                 blend=blend)


def _rig(top: str = "multiply", glow: str = "additive") -> Rig:
    return Rig(Canvas(64, 64), [
        _square("base", (200, 120, 60, 255), (4, 4, 40, 40), "normal"),
        _square("shade", (120, 160, 255, 200), (20, 20, 40, 40), top),
        _square("glow", (60, 60, 30, 255), (10, 30, 20, 20), glow),
    ], [], [], {})


def test_the_renderers_agree_and_each_mode_draws_its_equation():
    rig = _rig()
    gl, ref = render(rig, size=64), render_reference(rig, size=64)
    assert psnr(gl.astype(float), ref.astype(float), 255.0) >= 40.0
    normal = render(_rig("normal", "normal"), size=64).astype(int)
    out = gl.astype(int)
    # multiply over the base darkens it by the shade's colour; over nothing it adds nothing
    base, shade = np.array([200, 120, 60]), np.array([120, 160, 255]) * 200 / 255
    want = base * shade / 255 + base * (1 - 200 / 255)
    assert np.abs(out[30, 30, :3] - want).max() <= 2 and out[30, 30, 3] == 255
    assert out[55, 55, 3] == 0 and normal[55, 55, 3] > 0
    # additive adds to what is below (clamped at white) and leaves alpha as it is
    assert np.abs(out[35, 15, :3] - np.minimum(base + np.array([60, 60, 30]), 255)).max() <= 2
    assert out[35, 15, 3] == 255 and out[47, 15, 3] == 0 and normal[47, 15, 3] == 255


def test_the_bundle_keeps_blend_and_reads_version_1(tmp_path, bundle_variant):
    rig = _rig()
    save(rig, tmp_path / "b.bunraku")
    assert [l.blend for l in load(tmp_path / "b.bunraku").layers] == ["normal", "multiply", "additive"]
    doc = json.loads((tmp_path / "b.bunraku" / "rig.json").read_text())
    assert doc["asset"]["version"] == 3 and [d["blend"] for d in doc["layers"]] == ["normal", "multiply", "additive"]

    def variant(name, edit):
        return bundle_variant(tmp_path / "b.bunraku", name, edit)

    def as_v1(d):  # what the importer wrote before version 2
        d["asset"]["version"] = 1
        d["meta"] = {"blend_modes": {"shade": "multiply", "glow": "additive", "gone": "multiply"}, "keep": 1}
        for layer in d["layers"]:
            del layer["blend"], layer["masks"], layer["mask_inverted"]

    old = load(variant("v1.bunraku", as_v1))
    assert [l.blend for l in old.layers] == ["normal", "multiply", "additive"] and old.meta == {"keep": 1}
    for name, edit, says in (
        ("bad.bunraku", lambda d: d["layers"][1].update(blend="screen"), r"layers\[1\]\.blend"),
        ("mixed.bunraku", lambda d: (as_v1(d), d["layers"][0].update(blend="normal")), "a version 1 bundle has no layer blend"),
    ):
        with pytest.raises(BundleError, match=says) as e:
            load(variant(name, edit))
        assert "\n" not in str(e.value)


def test_exports_carry_the_modes(tmp_path):
    from psd_tools import PSDImage
    from psd_tools.constants import BlendMode

    from bunraku.cubism.core import CubismModel
    from bunraku.export.cubism import export_cubism
    from bunraku.export.inochi2d import export_inochi2d
    from bunraku.export.psd import export_psd

    rig = _rig()
    res = export_cubism(rig, tmp_path / "c")
    m = CubismModel.from_file(tmp_path / "c" / res.moc3)
    m.update()
    assert [d.blend_mode for d in m.drawables()] == [0, 2, 1]
    modes = [layer.blend_mode for layer in PSDImage.open(export_psd(rig, tmp_path / "r.psd"))]
    assert modes == [BlendMode.NORMAL, BlendMode.MULTIPLY, BlendMode.LINEAR_DODGE]
    export_inochi2d(rig, tmp_path / "i.inp")
    assert b'"blend_mode":"Multiply"' in (tmp_path / "i.inp").read_bytes().replace(b" ", b"")


def test_a_real_models_multiply_layers_in_the_official_framework(samples_dir, tmp_path):
    """Mao (a Live2D sample) draws five layers multiplied. Imported, exported and drawn
    by the official framework, its rest pose matches the source model drawn by the same
    framework; drawing those layers as normal, as the exporter did before, loses ~6 dB."""
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.cubism.official_render import OfficialRendererUnavailable, render_official
    from bunraku.export.cubism import export_cubism

    (model,) = find_models(samples_dir / "Mao")
    rig, rep = to_rig(load_source(model), max_size=512)
    assert sum(l.blend == "multiply" for l in rig.layers) == 5
    size = (rig.canvas.width, rig.canvas.height)
    flat = dataclasses.replace(rig, layers=[dataclasses.replace(l, blend="normal") for l in rig.layers])

    def over_white(x):
        a = x[..., 3:4].astype(float) / 255
        return x[..., :3] * a + 255 * (1 - a)

    try:
        (src,) = render_official(model, [{}], size)
        dbs = []
        for name, r in (("blend", rig), ("flat", flat)):
            res = export_cubism(r, tmp_path / name)
            (img,) = render_official(tmp_path / name / res.model3, [{}], size)
            dbs.append(psnr(over_white(img), over_white(src), 255.0))
    except OfficialRendererUnavailable as e:
        pytest.skip(f"official Cubism renderer unavailable here: {e}")
    assert dbs[0] >= 36.0 and dbs[0] > dbs[1] + 3.0, dbs  # measured 37.6 and 33.7 dB


def test_a_psds_multiply_and_linear_dodge_layers_rig_as_such(tmp_path):
    """A PSD shading a face by Multiply and lighting it by Linear Dodge (Add): the rig
    keeps both modes (the same equations over an opaque backdrop), a stack folder keeps
    them, and other modes are still noted and drawn as normal."""
    from PIL import Image
    from psd_tools import PSDImage
    from psd_tools.constants import BlendMode

    from bunraku.decompose import load_layer_stack, write_stack
    from bunraku.pipeline import rig_from_stack

    def rect(x0, y0, x1, y1, rgba):
        im = np.zeros((48, 48, 4), np.uint8)
        im[y0:y1, x0:x1] = rgba
        return Image.fromarray(im)

    psd = PSDImage.new("RGBA", (48, 48))
    psd.create_pixel_layer(rect(4, 4, 44, 44, (220, 180, 150, 255)), name="face")
    psd.create_pixel_layer(rect(10, 10, 30, 30, (128, 128, 255, 255)), name="shade", blend_mode=BlendMode.MULTIPLY)
    psd.create_pixel_layer(rect(20, 20, 40, 40, (30, 30, 30, 255)), name="light", blend_mode=BlendMode.LINEAR_DODGE)
    psd.create_pixel_layer(rect(0, 0, 8, 8, (9, 200, 9, 255)), name="glow", blend_mode=BlendMode.SCREEN)
    psd.save(tmp_path / "b.psd")
    stack = load_layer_stack(tmp_path / "b.psd")
    assert [l.blend for l in stack.layers] == ["normal", "multiply", "additive", "normal"]
    assert any("SCREEN" in n for n in stack.notes) and not any("MULTIPLY" in n for n in stack.notes)
    again = load_layer_stack(write_stack(stack, tmp_path / "stack"))
    assert [l.blend for l in again.layers] == [l.blend for l in stack.layers]
    rig, _, _ = rig_from_stack(stack)
    assert [l.blend for l in rig.layers] == ["normal", "multiply", "additive", "normal"]
    img = render(rig, size=48).astype(int)
    assert np.abs(img[15, 15, :3] - np.array([220, 180, 150]) * np.array([128, 128, 255]) / 255).max() <= 3
    assert np.abs(img[35, 35, :3] - np.array([250, 210, 180])).max() <= 3
