"""PSD and PNG-folder input: order, groups, clipping, hidden layers, blend modes, names."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from psd_tools import PSDImage
from psd_tools.constants import BlendMode

from bunraku.decompose import load_layer_stack, write_stack
from bunraku.decompose.crop import MARGIN_PX, place_on_canvas
from bunraku.decompose.names import FALLBACK, classify
from bunraku.errors import UserError

W, H = 40, 30


def _rect(x0, y0, x1, y1, rgba) -> Image.Image:
    a = np.zeros((H, W, 4), np.uint8)
    a[y0:y1, x0:x1] = rgba
    return Image.fromarray(a)


def _named(layer, name: str):
    # psd-tools writes a name given at creation as a Mac Roman Pascal string only; the
    # setter also stores the Unicode name block (what Photoshop writes for CJK names).
    layer.name = name
    return layer


@pytest.fixture
def psd_path(tmp_path: Path) -> Path:
    psd = PSDImage.new("RGBA", (W, H))
    _named(psd.create_pixel_layer(_rect(0, 0, W, H, (10, 20, 30, 255))), "背景")
    _named(psd.create_pixel_layer(_rect(5, 5, 20, 25, (200, 100, 50, 255))), "顔")
    shade = _named(psd.create_pixel_layer(_rect(0, 0, 12, H, (128, 128, 128, 255)),
                                          blend_mode=BlendMode.MULTIPLY), "影")
    shade.clipping = True
    eye = _named(psd.create_group(opacity=128), "右目")
    _named(eye.create_pixel_layer(_rect(6, 8, 10, 12, (255, 255, 255, 255))), "白目")
    _named(eye.create_pixel_layer(_rect(7, 9, 9, 11, (0, 0, 255, 255))), "瞳")
    hidden = psd.create_group(name="hidden")
    _named(hidden.create_pixel_layer(_rect(0, 0, 5, 5, (1, 2, 3, 255))), "前髪")
    hidden.visible = False
    off = psd.create_pixel_layer(_rect(30, 2, 38, 6, (9, 9, 9, 255)), name="mouth")
    off.visible = False
    psd.create_pixel_layer(_rect(25, 20, 35, 28, (50, 200, 50, 255)), name="Layer 7",
                           blend_mode=BlendMode.SCREEN)
    path = tmp_path / "t.psd"
    psd.save(path)
    return path


def test_psd_order_groups_clipping_hidden(psd_path):
    stack = load_layer_stack(psd_path)
    assert (stack.width, stack.height) == (W, H)
    names = [l.name for l in stack.layers]
    # back to front; the clipped shade its own layer clipped to 顔, hidden group and layer gone
    assert names == ["背景", "顔", "影", "白目", "瞳", "Layer 7"]
    bg, face, shade, white, iris, other = stack.layers
    assert bg.static and not face.static
    assert face.cls == "face/skin"
    # sides from the group name 右目 (the character's right)
    assert white.cls == "eyes/white_r" and iris.cls == "eyes/iris_r"
    assert white.part == "右目"
    # group opacity 128/255 multiplies into the children's alpha
    assert white.texture[..., 3].max() == 128
    # clipping: the shade keeps its own pixels and blend, clipped to the face (its class,
    # since its name says nothing); drawn, the multiply lands inside the face only
    assert shade.masks == (1,) and shade.blend == "multiply" and shade.cls == "face/skin"
    assert face.masks == () and tuple(place_on_canvas(face.texture, face.box, W, H)[10, 8]) == (200, 100, 50, 255)
    from bunraku.pipeline import rig_from_stack
    from bunraku.render import render

    drawn = render(rig_from_stack(stack)[0])
    assert np.abs(drawn[20, 8, :3].astype(int) - (100, 50, 25)).max() <= 2
    assert tuple(drawn[20, 15, :3]) == (200, 100, 50)
    assert tuple(drawn[20, 2, :3]) == (10, 20, 30)  # the shade does not leak outside the face
    # 2-px transparent margin around the alpha box
    assert face.box == (5 - MARGIN_PX, 5 - MARGIN_PX, 15 + 2 * MARGIN_PX, 20 + 2 * MARGIN_PX)
    assert face.texture[:MARGIN_PX, :, 3].max() == 0
    assert other.cls == FALLBACK
    notes = "\n".join(stack.notes)
    assert "SCREEN" in notes and "Layer 7" in notes and "name not recognised" in notes
    assert "影" not in notes  # a clipped layer's blend mode is exact, not reported


def test_stack_roundtrip(psd_path, tmp_path):
    stack = load_layer_stack(psd_path)
    out = write_stack(stack, tmp_path / "stack")
    again = load_layer_stack(out)
    assert [(l.name, l.cls, l.box, l.static, l.part) for l in again.layers] == \
        [(l.name, l.cls, l.box, l.static, l.part) for l in stack.layers]
    for a, b in zip(again.layers, stack.layers):
        np.testing.assert_array_equal(a.texture, b.texture)
    assert again.notes == stack.notes
    with pytest.raises(UserError, match="already exists"):
        write_stack(stack, out)
    before = sorted((p.name, p.read_bytes()) for p in out.iterdir())
    write_stack(stack, out, force=True)
    assert sorted((p.name, p.read_bytes()) for p in out.iterdir()) == before


def test_png_folder_order_and_positions(tmp_path):
    d = tmp_path / "pngs"
    d.mkdir()
    _rect(0, 0, W, H, (0, 0, 0, 255)).save(d / "10_体.png")
    _rect(2, 2, 6, 6, (9, 9, 9, 255)).save(d / "2_後ろ髪.png")
    stack = load_layer_stack(d)
    assert [l.name for l in stack.layers] == ["後ろ髪", "体"]  # natural order: 2 before 10
    assert [l.cls for l in stack.layers] == ["hair/back", "torso/body"]
    small = np.zeros((4, 4, 4), np.uint8)
    small[1:3, 1:3] = (255, 0, 0, 255)
    Image.fromarray(small).save(d / "eye_l.png")
    with pytest.raises(UserError, match="eye_l.png: is 4x4 but the canvas is 40x30"):
        load_layer_stack(d)
    (d / "order.txt").write_text("# back to front\n10_体.png\neye_l.png 30 10\n2_後ろ髪.png\n")
    stack = load_layer_stack(d)
    assert [l.name for l in stack.layers] == ["体", "eye_l", "後ろ髪"]
    assert stack.layers[1].box == (31 - MARGIN_PX, 11 - MARGIN_PX, 2 + 2 * MARGIN_PX, 2 + 2 * MARGIN_PX)
    assert stack.layers[1].cls == "eyes/lash_l"


@pytest.mark.parametrize("make, message", [
    (lambda p: p.write_bytes(b"not a psd"), "not a readable PSD"),
    (lambda p: None, "no such file"),
])
def test_psd_bad_input(tmp_path, make, message):
    path = tmp_path / "bad.psd"
    make(path)
    with pytest.raises(UserError, match=message) as e:
        load_layer_stack(path)
    assert "\n" not in str(e.value)


def test_cmyk_psd_refused(tmp_path):
    psd = PSDImage.new("CMYK", (8, 8))
    path = tmp_path / "c.psd"
    psd.save(path)
    with pytest.raises(UserError, match="CMYK"):
        load_layer_stack(path)


def test_not_layered(tmp_path):
    p = tmp_path / "x.txt"
    p.write_text("hi")
    with pytest.raises(UserError, match="not layered input"):
        load_layer_stack(p)


@pytest.mark.parametrize("names, expected", [
    (["前髪"], "hair/front"), (["後ろ髪"], "hair/back"), (["横髪", "左"], "hair/side_l"),
    (["顔"], "face/skin"), (["白目L"], "eyes/white_l"), (["瞳", "右目"], "eyes/iris_r"),
    (["まつ毛 左"], "eyes/lash_l"), (["眉R"], "eyes/brow_r"), (["口"], "mouth/lips"),
    (["首"], "torso/neck"), (["体"], "torso/body"), (["腕L"], "arms/upper_l"),
    (["手R"], "arms/hand_r"), (["スカート"], "lower_body/skirt"), (["脚 左"], "lower_body/leg_l"),
    (["前发"], "hair/front"), (["后发"], "hair/back"), (["脸"], "face/skin"),
    (["眼白 右"], "eyes/white_r"), (["瞳孔左"], "eyes/iris_l"), (["睫毛R"], "eyes/lash_r"),
    (["眉毛L"], "eyes/brow_l"), (["嘴"], "mouth/lips"), (["脖子"], "torso/neck"),
    (["身体"], "torso/body"), (["手臂 右"], "arms/upper_r"), (["裙子"], "lower_body/skirt"),
    (["腿L"], "lower_body/leg_l"), (["EyeWhite_L"], "eyes/white_l"), (["hair_front"], "hair/front"),
    (["ArmR"], "arms/upper_r"), (["手首", "右腕"], "arms/hand_r"), (["猫耳"], "head_accessory/ornament"),
    (["歯"], "mouth/inner"), (["ハイライト", "目L"], "eyes/iris_l"), (["year"], FALLBACK),
])
def test_names(names, expected):
    assert classify(names, 0.0, 100).subclass == expected


def test_side_from_position():
    # the character's left appears on the viewer's right
    assert classify(["白目"], 80.0, 100).subclass == "eyes/white_l"
    assert classify(["白目"], 20.0, 100).subclass == "eyes/white_r"
    assert classify(["白目"], 20.0, 100).side_from == "position"


def test_example_psd_loads_with_the_right_classes():
    from bunraku.example.files import example_bundle_path, example_psd_path
    from bunraku.rig import load

    stack = load_layer_stack(example_psd_path())
    rig = load(example_bundle_path())
    assert (stack.width, stack.height) == (rig.canvas.width, rig.canvas.height)
    assert stack.notes == []
    by_name = {l.name: l for l in rig.layers}
    assert sorted(by_name) == sorted(l.name for l in stack.layers)
    for layer in stack.layers:
        truth = by_name[layer.name]
        assert layer.cls == truth.cls, layer.name
        got = place_on_canvas(layer.texture, layer.box, stack.width, stack.height)
        want = place_on_canvas(truth.texture, truth.box, stack.width, stack.height)
        np.testing.assert_array_equal(got[..., 3], want[..., 3])
        visible = want[..., 3] > 0
        # psd-tools composites premultiplied: straight colour may round by 1 at low alpha
        assert np.abs(got[visible].astype(int) - want[visible]).max() <= 1, layer.name
