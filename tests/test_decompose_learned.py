"""The learned decomposer's splitting, ordering and completion (on a fixed segmentation),
its weights file checks, and the shipped weights on the built-in example."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bunraku.bench.stage1 import composite, score_stage1
from bunraku.decompose.learned.infer import LearnedDecomposer, shipped_weights
from bunraku.decompose.learned.net import IN_CHANNELS, WIDTHS, SegNet, make_input
from bunraku.decompose.learned.weights import load_weights, save_weights
from bunraku.decompose.stack import LayerStack, StackLayer
from bunraku.errors import UserError
from bunraku.rig.taxonomy import SUBCLASS_IDS

S = 64
SKIN, IRIS, TAIL = (SUBCLASS_IDS.index(s) for s in ("face/skin", "eyes/iris_r", "hair/tail"))


class FixedSegmentation(LearnedDecomposer):
    """The decomposer with its network replaced by a given label map."""

    def __init__(self, labels: np.ndarray, complete: bool):
        order = {s: 0.5 for s in SUBCLASS_IDS} | {"face/skin": 0.4, "eyes/iris_r": 0.6, "hair/tail": 0.1}
        super().__init__(None, {"labels": list(SUBCLASS_IDS), "input": 64, "draw_order": order}, complete)
        self.fixed = labels

    def segment(self, colour, alpha):
        out = self.fixed.copy()
        out[alpha <= 0] = -1
        return out


def _disk(cx, cy, r):
    yy, xx = np.mgrid[:S, :S]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


def _scene():
    face, eye = _disk(32, 32, 18), _disk(26, 30, 5)
    tail_l, tail_r = _disk(58, 50, 4) & ~face, _disk(6, 50, 4) & ~face
    image = np.zeros((S, S, 4), np.uint8)
    image[face] = (240, 200, 180, 255)
    image[eye] = (30, 60, 200, 255)
    image[tail_l | tail_r] = (90, 50, 20, 255)
    labels = np.full((S, S), -1)
    labels[face] = SKIN
    labels[eye] = IRIS
    labels[tail_l | tail_r] = TAIL
    labels[40, 40] = IRIS  # a one-pixel speck: cleaned into the face
    return image, labels, eye


@pytest.mark.parametrize("complete", [True, False])
def test_split_order_and_completion(complete):
    image, labels, eye = _scene()
    stack = FixedSegmentation(labels, complete).decompose(image)
    names = [l.name for l in stack.layers]
    # tails first (draw position 0.1), split about the centre: character's left = viewer's right
    assert names == ["hair/tail R", "hair/tail L", "face/skin", "eyes/iris_r"]
    tail_r, tail_l = stack.layers[0], stack.layers[1]
    assert tail_r.box[0] < 32 < tail_l.box[0]
    face = stack.layers[2]
    x, y, w, h = face.box
    centre = face.texture[30 - y, 26 - x]
    if complete:
        # the face continues behind the eye, filled with skin colour
        assert centre[3] == 255 and np.abs(centre[:3].astype(int) - (240, 200, 180)).max() <= 2
    else:
        assert centre[3] == 0
    # the speck went back to the face: no iris pixel at (40, 40)
    iris = stack.layers[3]
    ix, iy, iw, ih = iris.box
    assert not (ix <= 40 < ix + iw and iy <= 40 < iy + ih) or iris.texture[40 - iy, 40 - ix, 3] == 0
    # the stack recomposes the image
    truth = LayerStack(S, S, [StackLayer("all", "face/skin", image, (0, 0, S, S))])
    s = score_stage1(stack, truth)
    assert s.psnr > 30 and s.iou_full > 0.97


def test_encoder_frozen_except_tuned_blocks():
    torch.manual_seed(0)
    net = SegNet(len(SUBCLASS_IDS), IN_CHANNELS, WIDTHS, tune_blocks=2).train()
    assert not net.encoder.training  # batch-norm statistics stay ImageNet's
    before = {k: v.clone() for k, v in net.state_dict().items()}
    opt = torch.optim.SGD([p for p in net.parameters() if p.requires_grad], lr=0.1)
    x = make_input(torch.randint(0, 256, (2, 64, 64, 4), dtype=torch.uint8))
    out = net(x)
    assert out.shape == (2, len(SUBCLASS_IDS), 64, 64)
    out.square().mean().backward()
    opt.step()
    after = net.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    stored = set(net.trainable_state())
    assert changed and changed <= stored
    n = len(net.encoder._blocks)
    assert any(k.startswith(f"encoder._blocks.{n - 1}.") for k in changed)
    assert not any(k.startswith(f"encoder._blocks.{n - 3}.") for k in stored)
    assert not any(k.startswith("encoder._conv_stem") for k in stored)


def test_weights_roundtrip_and_mismatch(tmp_path):
    torch.manual_seed(0)
    net = SegNet(len(SUBCLASS_IDS), IN_CHANNELS, WIDTHS, tune_blocks=1)
    meta = {"labels": list(SUBCLASS_IDS), "input": 64, "draw_order": {}}
    path = tmp_path / "w.safetensors"
    save_weights(net, meta, path)
    loaded, m = load_weights(path)
    assert m == meta and loaded.tune_blocks == 1
    for k, v in net.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file
    with safe_open(str(path), "pt") as f:
        header = f.metadata()
    # one metadata entry: safetensors orders several differently from one process to the
    # next, and the same weights must be the same bytes
    assert list(header) == ["bunraku"]
    tensors = load_file(str(path))
    tensors.pop(next(iter(tensors)))
    save_file(tensors, str(path), metadata=header)
    with pytest.raises(UserError, match="do not fit the network"):
        load_weights(path)
    (tmp_path / "junk.safetensors").write_bytes(b"junk")
    with pytest.raises(UserError, match="not a decomposer weights file"):
        load_weights(tmp_path / "junk.safetensors")


def test_shipped_weights_on_the_example():
    if shipped_weights() is None:
        pytest.skip("no shipped decomposer weights")
    from PIL import Image

    from bunraku.decompose import load_layer_stack
    from bunraku.decompose.flat import decompose_image
    from bunraku.example.files import example_flat_png_path, example_psd_path

    stack = decompose_image(example_flat_png_path())
    gt = load_layer_stack(example_psd_path())
    assert "learned-segnet" in stack.source
    assert len(stack.layers) >= 4
    assert all(l.cls in SUBCLASS_IDS for l in stack.layers)
    flat = np.array(Image.open(example_flat_png_path()).convert("RGBA"))
    truth = LayerStack(gt.width, gt.height, [StackLayer("all", "torso/body", flat, (0, 0, gt.width, gt.height))])
    assert score_stage1(stack, truth).psnr > 30
    # deterministic
    again = decompose_image(example_flat_png_path())
    assert [l.box for l in again.layers] == [l.box for l in stack.layers]
    for a, b in zip(again.layers, stack.layers):
        np.testing.assert_array_equal(a.texture, b.texture)
    assert composite(stack).shape == (gt.height, gt.width, 3)


@pytest.mark.parametrize("folder", ["Wanko", "Mark"])
def test_ground_truth_stack_recomposes_the_render(samples_dir, folder):
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.render import render
    from bunraku.render.compare import psnr
    from bunraku.train.stage1.corpus import gt_stack, random_pose

    (model,) = [m for m in find_models(samples_dir / folder) if m.name.endswith(".model3.json")]
    rig, _ = to_rig(load_source(model), max_size=512)
    parts = {l.part or l.id for l in rig.layers}
    for values in (rig.rest_values(), random_pose(rig, np.random.default_rng(3))):
        gt = gt_stack(rig, values, 256)
        truth = render(rig, values, size=256, background=(255, 255, 255))[..., :3]
        assert psnr(composite(gt), truth, 255.0) > 45
        names = [l.name for l in gt.layers]
        assert len(set(names)) == len(names) and len(names) >= len(parts) - 1


def test_an_enclosed_part_is_drawn_in_front():
    from bunraku.decompose.learned.infer import enclosed_in_front

    yy, xx = np.mgrid[:S, :S]
    mouth = (xx - 32) ** 2 + (yy - 40) ** 2 <= 5 ** 2
    face = ((xx - 32) ** 2 + (yy - 32) ** 2 <= 18 ** 2) & ~mouth
    tail = ((xx - 58) ** 2 + (yy - 50) ** 2 <= 6 ** 2) & ~face & ~mouth
    # back to front as a subclass table might give it: the mouth behind the face
    parts = [("hair/tail", tail), ("mouth/lips", mouth), ("face/skin", face)]
    assert [n for n, _ in enclosed_in_front(parts)] == ["hair/tail", "face/skin", "mouth/lips"]
    # a part beside another, not inside it, keeps its place
    assert [n for n, _ in enclosed_in_front(parts[::2])] == ["hair/tail", "face/skin"]


def test_large_pieces_of_one_subclass_are_layers_of_their_own():
    # two large skin regions (hands, say) and a speck of skin near the right one
    image = np.zeros((S, S, 4), np.uint8)
    left, right, speck = _disk(14, 32, 9), _disk(48, 32, 9), _disk(48, 50, 2)
    image[left | right | speck] = (240, 200, 180, 255)
    labels = np.where(left | right | speck, SKIN, -1)
    stack = FixedSegmentation(labels, complete=False).decompose(image)
    assert [l.name for l in stack.layers] == ["face/skin", "face/skin #2"]
    assert [l.cls for l in stack.layers] == ["face/skin", "face/skin"]
    xs = sorted(l.box[0] for l in stack.layers)
    assert xs[0] < 10 and xs[1] > 32
    # the speck (below the split size) went to the layer nearest to it
    ys = {l.box[0]: l.box[1] + l.box[3] for l in stack.layers}
    assert ys[xs[1]] >= ys[xs[0]] + 8


def test_no_layer_continues_under_the_soft_silhouette():
    # a face whose right half is covered by hair, with an anti-aliased outline (alpha
    # ramps over ~2 px)
    yy, xx = np.mgrid[:S, :S].astype(np.float64)
    cover = np.clip(20.5 - np.hypot(xx - 32, yy - 32), 0, 1)
    hair = xx >= 32
    image = np.zeros((S, S, 4), np.uint8)
    image[..., :3] = np.where(hair[..., None], (60, 30, 20), (240, 200, 180))
    image[..., 3] = np.round(cover * 255)
    labels = np.where(cover > 0, np.where(hair, TAIL, SKIN), -1)
    d = FixedSegmentation(labels, complete=True)
    d.order["hair/tail"] = 0.9  # in front of the face
    stack = d.decompose(image)
    face = next(l for l in stack.layers if l.cls == "face/skin")
    x, y, w, h = face.box
    assert face.texture[32 - y, 33 - x, 3] == 255  # the face continues behind the hair
    # ... but not under the hair's soft rim, where it would show through the outline
    a = image[..., 3:].astype(np.float64) / 255.0
    flat = np.round(image[..., :3] * a + 255 * (1 - a)).astype(int)
    rim = (image[..., 3] > 0) & (image[..., 3] < 255)
    assert np.abs(composite(stack).astype(int) - flat).max(-1)[rim].max() <= 1


def test_paired_parts_take_their_side_from_their_position():
    # both irises labelled the character's right, as the network often does: the one on
    # the viewer's right is the character's left
    image, labels, _ = _scene()
    right_eye = _disk(40, 30, 4)
    image[right_eye] = (30, 60, 200, 255)
    labels[right_eye] = IRIS
    stack = FixedSegmentation(labels, complete=False).decompose(image)
    irises = {l.cls: l.box[0] for l in stack.layers if l.cls.startswith("eyes/iris")}
    assert set(irises) == {"eyes/iris_l", "eyes/iris_r"}
    assert irises["eyes/iris_r"] < 32 < irises["eyes/iris_l"]
