"""PSD export: psd-tools reads it back; the decompose PSD path re-imports it."""

from __future__ import annotations

import numpy as np
import pytest
from psd_tools import PSDImage

from bunraku.decompose.psd import load_psd
from bunraku.errors import UserError
from bunraku.example import example_bundle_path
from bunraku.export.psd import export_psd
from bunraku.rig import load


@pytest.fixture(scope="module")
def example():
    return load(example_bundle_path())


@pytest.fixture(scope="module")
def psd_path(example, tmp_path_factory):
    return export_psd(example, tmp_path_factory.mktemp("psd") / "example.psd")


def test_layers_read_back(example, psd_path):
    psd = PSDImage.open(psd_path)
    assert psd.size == (example.canvas.width, example.canvas.height)
    assert psd.pil_mode == "RGBA"
    pixel = [l for l in psd.descendants() if l.kind == "pixel"]
    assert [l.name for l in pixel] == [l.name for l in example.layers]
    for pl, l in zip(pixel, example.layers):
        x, y, w, h = l.box
        assert (pl.left, pl.top) == (x, y) and (pl.width, pl.height) == (w, h)
        got = np.asarray(pl.topil().convert("RGBA"))
        seen = l.texture[..., 3] > 0
        np.testing.assert_array_equal(got[..., 3], l.texture[..., 3])
        np.testing.assert_array_equal(got[seen], l.texture[seen])
    groups = {l.name for l in psd.descendants() if l.kind == "group"}
    assert groups == {n for l in example.layers for n in l.part.split("/") if n}


def test_reimport(example, psd_path):
    stack = load_psd(psd_path)
    assert [s.name for s in stack.layers] == [l.name for l in example.layers]
    for s, l in zip(stack.layers, example.layers):
        x, y, w, h = l.box
        sx, sy, sw, sh = s.box
        # the importer crops to the alpha box (plus a margin): same pixels on the canvas
        canvas_a = np.zeros((example.canvas.height + 64, example.canvas.width + 64), np.uint8)
        canvas_b = canvas_a.copy()
        canvas_a[32 + y : 32 + y + h, 32 + x : 32 + x + w] = l.texture[..., 3]
        canvas_b[32 + sy : 32 + sy + sh, 32 + sx : 32 + sx + sw] = s.texture[..., 3]
        np.testing.assert_array_equal(canvas_a, canvas_b)


def test_refuses_to_overwrite(example, psd_path):
    with pytest.raises(UserError, match="already exists"):
        export_psd(example, psd_path)


# -- clipping masks ------------------------------------------------------------------------


def _quad(cv, lid, box, rgb, alpha=255, part="face", **kw):
    """A layer of one quad at canvas box ``box``: one colour, texture alpha ``alpha``."""
    from bunraku.rig import Layer, Mesh

    x, y, w, h = box
    corners = cv.to_frame(np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]], np.float64))
    tex = np.zeros((h, w, 4), np.uint8)
    tex[..., :3] = rgb
    tex[..., 3] = alpha
    return Layer(lid, lid, "face/skin", tex, box,
                 Mesh(corners, [[0, 1, 2], [0, 2, 3]], [[0, 0], [1, 0], [1, 1], [0, 1]]), part=part, **kw)


@pytest.fixture(scope="module")
def masked():
    """Two layers PSD clipping holds (one mask, the opaque layer beneath, the second past
    the first), and three it does not: inverted, clipped by a layer of opacity 0 (its
    texture half transparent), clipped by two layers."""
    from bunraku.rig import Canvas, Parameter, Rig
    from bunraku.rig.model import validate

    cv = Canvas(64, 64)
    rig = Rig(cv, [
        _quad(cv, "skin", (16, 16, 32, 32), (220, 180, 150)),
        _quad(cv, "iris", (8, 20, 24, 24), (40, 40, 200), masks=("skin",)),
        _quad(cv, "lash", (30, 10, 24, 14), (10, 10, 10), masks=("skin",)),
        _quad(cv, "shade", (4, 4, 28, 28), (90, 30, 30), masks=("skin",), mask_inverted=True),
        _quad(cv, "hidden", (36, 36, 20, 20), (0, 255, 0), alpha=128, opacity=0.0),
        _quad(cv, "cheek", (30, 30, 30, 30), (250, 100, 100), masks=("hidden",)),
        _quad(cv, "both", (0, 40, 64, 10), (200, 200, 0), masks=("skin", "hidden")),
    ], [Parameter("ParamAngleX", -30, 0, 30)])
    validate(rig)
    return rig


def _on_canvas(layer, w=64, h=64):
    """``layer``'s texture alpha in [0, 1] on the canvas, at its box."""
    out = np.zeros((h, w))
    x, y, bw, bh = layer.box
    out[y : y + bh, x : x + bw] = layer.texture[..., 3] / 255.0
    return out


def test_clipping_flags_and_baked_masks(masked, tmp_path):
    notes: list[str] = []
    psd = PSDImage.open(export_psd(masked, tmp_path / "m.psd", notes=notes))
    pixel = {l.name: l for l in psd.descendants() if l.kind == "pixel"}
    assert [pixel[l.id].clipping for l in masked.layers] == [False, True, True, False, False, False, False]
    assert [c.name for c in pixel["skin"].clip_layers] == ["iris", "lash"]
    # clipped by the flag: pixels as they are
    for lid in ("skin", "iris", "lash", "hidden"):
        np.testing.assert_array_equal(np.asarray(pixel[lid].topil().convert("RGBA")), masked.layer(lid).texture)
    skin, hidden = _on_canvas(masked.layer("skin")), _on_canvas(masked.layer("hidden"))
    cover = {"shade": 1 - skin, "cheek": hidden, "both": 1 - (1 - skin) * (1 - hidden)}
    for lid, c in cover.items():
        l = masked.layer(lid)
        x, y, w, h = l.box
        got = np.asarray(pixel[lid].topil().convert("RGBA"))
        want = np.round(l.texture[..., 3] * c[y : y + h, x : x + w]).astype(np.uint8)
        np.testing.assert_array_equal(got[..., 3], want)
        assert not got[want == 0].any()  # zeroed outside the mask
        assert (want == 0).any() and (want > 0).any()
        np.testing.assert_array_equal(got[want > 0][:, :3], l.texture[want > 0][:, :3])
    assert len(notes) == 1 and "3 clipped layers" in notes[0]
    assert all(repr(n) in notes[0] for n in ("shade", "cheek", "both"))


def test_a_masked_psd_composites_as_the_renderer_draws(masked):
    """psd-tools composites the clipping group and the baked layers as the reference
    renderer draws the masks (within 2 levels: its 2x supersampling)."""
    import io

    from bunraku.export.psd import build_psd
    from bunraku.render.reference import render_reference

    buf = io.BytesIO()
    build_psd(masked).save(buf)
    buf.seek(0)
    comp = np.asarray(PSDImage.open(buf).composite(force=True).convert("RGBA")).astype(float)
    ref = render_reference(masked).astype(float)
    assert np.abs(comp[..., 3] - ref[..., 3]).max() <= 2
    prem = np.abs(comp[..., :3] * comp[..., 3:] - ref[..., :3] * ref[..., 3:]) / 255
    assert prem.max() <= 2


def test_the_examples_irises_clip_as_photoshop_clips_them(example, psd_path):
    """Each iris of the example is clipped to the eye white right beneath it: exactly
    those two layers get Photoshop's clipping flag, nothing is baked, no note; a rig
    without masks writes no flag at all."""
    import dataclasses

    from bunraku.export.psd import clipping_flags, psd_notes

    assert sorted(l.id for l in example.layers if l.masks) == ["iris_l", "iris_r"]
    assert sorted(l.name for l in PSDImage.open(psd_path).descendants() if l.clipping) == ["Iris L", "Iris R"]
    assert psd_notes(example) == []
    bare = dataclasses.replace(example, layers=[dataclasses.replace(l, masks=()) for l in example.layers])
    assert not any(clipping_flags(bare)) and psd_notes(bare) == []


def test_clipping_stays_inside_a_group(masked):
    """A PSD clips only to a sibling: a mask layer in another group is baked."""
    import dataclasses

    from bunraku.export.psd import clipping_flags

    moved = dataclasses.replace(masked, layers=[dataclasses.replace(l, part="eye") if l.id == "lash" else l
                                                for l in masked.layers])
    assert clipping_flags(moved) == [False, True, False, False, False, False, False]
    translucent = dataclasses.replace(masked, layers=[dataclasses.replace(l, opacity=0.5) if l.id == "skin" else l
                                                      for l in masked.layers])
    assert not any(clipping_flags(translucent))  # the base's opacity would dim the group


def test_a_real_models_masks(samples_dir, tmp_path):
    """Mao (a Live2D sample): the layers PSD clipping holds get the flag, the rest are
    baked; composited by psd-tools, the PSD is closer to the renderer's drawing than the
    same PSD with its masks dropped (measured 33.8 against 30.8 dB)."""
    import dataclasses

    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.export.psd import clipping_flags
    from bunraku.render.reference import render_reference

    (model,) = find_models(samples_dir / "Mao")
    rig, _ = to_rig(load_source(model), max_size=256)
    flags = clipping_flags(rig)
    assert 0 < sum(flags) < sum(bool(l.masks) for l in rig.layers)
    notes: list[str] = []
    psd = PSDImage.open(export_psd(rig, tmp_path / "mao.psd", notes=notes))
    pixel = [l for l in psd.descendants() if l.kind == "pixel"]
    assert [l.clipping for l in pixel] == flags
    assert len(notes) == 1 and f"{sum(bool(l.masks) for l in rig.layers) - sum(flags)} clipped" in notes[0]
    for pl, l, f in zip(pixel, rig.layers, flags):
        if l.masks and not f and not l.mask_inverted:
            x, y, w, h = l.box
            union = np.zeros((rig.canvas.height, rig.canvas.width), bool)
            for m in l.masks:
                mx, my, mw, mh = rig.layer(m).box
                c = np.zeros_like(union)
                c[max(my, 0) : my + mh, max(mx, 0) : mx + mw] = True
                union |= c
            a = np.asarray(pl.topil().convert("RGBA"))[..., 3]
            assert not a[~union[y : y + h, x : x + w]].any()  # nothing outside the masks' boxes

    def prem(x):
        x = x.astype(float)
        return np.concatenate([x[..., :3] * x[..., 3:] / 255, x[..., 3:]], axis=-1)

    def psnr(a, b):
        return 10 * np.log10(255.0**2 / np.mean((prem(a) - prem(b)) ** 2))

    ref = render_reference(rig)
    flat = dataclasses.replace(rig, layers=[dataclasses.replace(l, masks=(), mask_inverted=False)
                                            for l in rig.layers])
    dropped = PSDImage.open(export_psd(flat, tmp_path / "flat.psd"))
    with_masks = psnr(np.asarray(psd.composite(force=True).convert("RGBA")), ref)
    without = psnr(np.asarray(dropped.composite(force=True).convert("RGBA")), ref)
    assert with_masks > without + 2.0, (with_masks, without)
