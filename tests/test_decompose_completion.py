"""The learned shape completion of hidden regions: its examples from a hand-made stack,
its loss, its wiring into the decomposer, and its weights file."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bunraku.decompose.learned.completion import (
    SIZE,
    CompletionNet,
    completion_loss,
    layer_cases,
    predict,
    samples_from_stack,
    to_tensor,
)
from bunraku.decompose.learned.net import SegNet
from bunraku.decompose.learned.weights import load_weights, save_weights
from bunraku.decompose.stack import LayerStack, StackLayer
from bunraku.errors import UserError

S = 96


def _stack() -> LayerStack:
    """A brown disk (back) half covered by a blue square (front)."""
    yy, xx = np.mgrid[:S, :S]
    disk = np.zeros((S, S, 4), np.uint8)
    disk[(xx - 40) ** 2 + (yy - 48) ** 2 <= 24 ** 2] = (120, 80, 40, 255)
    square = np.zeros((S, S, 4), np.uint8)
    square[30:70, 40:90] = (20, 40, 200, 255)
    return LayerStack(S, S, [StackLayer("back", "hair/back", disk, (0, 0, S, S)),
                             StackLayer("front", "face/skin", square, (0, 0, S, S))])


def test_cases_and_samples_from_a_stack():
    stack = _stack()
    cases = layer_cases(stack)
    assert len(cases) == 1  # only the back layer has something in front of it
    rgb, visible, covered, shape = cases[0]
    hidden = shape & covered
    assert hidden.any() and not (visible & covered).any()
    assert (visible | hidden).sum() == shape.sum()
    assert np.all(rgb[hidden] == (120, 80, 40))
    x, y = samples_from_stack(stack)
    assert x.shape == (1, SIZE, SIZE, 5) and y.shape == (1, SIZE, SIZE)
    assert x[0, ..., 3].max() == 255 and x[0, ..., 4].max() == 255  # visible, covered planes
    hidden_in = (y[0] > 0) & (x[0, ..., 4] == 255)  # true shape under the front layer
    assert hidden_in.any()
    # the input shows nothing of the hidden pixels (but resampled edge pixels)
    assert np.mean(x[0, ..., :3][hidden_in].max(axis=1) > 0) < 0.05


def test_loss_falls_when_fitting_one_example():
    torch.manual_seed(0)
    x, y = samples_from_stack(_stack())
    xb, yb = to_tensor(x), torch.from_numpy(y).float() / 255.0
    net = CompletionNet()
    opt = torch.optim.Adam(net.parameters(), lr=5e-3)
    first = None
    for _ in range(12):
        loss = completion_loss(net(xb), yb, xb)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.6 * first  # measured: 0.745 -> 0.214


def _always() -> CompletionNet:
    """A network whose output is constant: 'the layer continues everywhere'."""
    net = CompletionNet().eval()
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.fill_(10.0)
    return net


def test_predict_stays_inside_the_covered_region():
    rgb, visible, covered, _ = layer_cases(_stack())[0]
    shape = predict(_always(), rgb, visible, covered)
    assert shape.any() and not (shape & ~covered).any()


def test_decomposer_uses_the_completion_network():
    from tests.test_decompose_learned import SKIN, TAIL, FixedSegmentation

    # hair (back) behind a face that sticks out below it
    n = 64
    yy, xx = np.mgrid[:n, :n]
    hair = (xx - 32) ** 2 + (yy - 28) ** 2 <= 26 ** 2
    face = (xx - 32) ** 2 + (yy - 44) ** 2 <= 16 ** 2
    image = np.zeros((n, n, 4), np.uint8)
    image[hair] = (90, 50, 20, 255)
    image[face] = (240, 200, 180, 255)
    labels = np.full((n, n), -1)
    labels[hair] = TAIL
    labels[face] = SKIN
    classical = FixedSegmentation(labels, complete=True)
    learned = FixedSegmentation(labels, complete=True)
    learned.completion_net = _always()
    (hair_c, _face_c), (hair_l, face_l) = classical.decompose(image).layers, learned.decompose(image).layers
    assert hair_c.cls == hair_l.cls == "hair/tail" and face_l.cls == "face/skin"
    # the network continues the hair behind all of the face, past the visible part's
    # convex hull, which ends at the chord of the crescent
    area_c, area_l = (hair_c.texture[..., 3] > 0).sum(), (hair_l.texture[..., 3] > 0).sum()
    assert area_l >= (hair | face).sum() > area_c


def test_weights_roundtrip_and_wrong_kind(tmp_path):
    torch.manual_seed(0)
    net = CompletionNet()
    save_weights(net, {"steps": 0}, tmp_path / "c.safetensors")
    loaded, meta = load_weights(tmp_path / "c.safetensors", CompletionNet)
    assert meta == {"steps": 0}
    for k, v in net.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    with pytest.raises(UserError, match="not a SegNet architecture record"):
        load_weights(tmp_path / "c.safetensors", SegNet)  # wrong class for the file
