"""Learned completion of a layer's hidden region: where it continues behind the layers
in front of it (amodal shape completion), for the learned decomposer.

A layer cut from a flat illustration has holes where other layers cover it: the face
under the bangs and the eyes, the back hair behind the head, the torso behind the arms.
When the rig moves those layers, the holes show. Given the layer's visible pixels and
the region covered by the layers in front, ``CompletionNet`` predicts, on a square crop
around the layer (``crop_box``, ``SIZE`` px), where the layer continues: a logit per
pixel, and only pixels covered in front are ever added. The colour there is the
classical pull-push fill of the visible colour (``infer``): a network that also
predicted a correction to it did worse on held-out characters
(``benchmarks/bench_completion.py``), so colour stays classical.

Trained on the real rigs' part layers (``corpus.gt_stack``), whose hidden pixels are
known: ``samples_from_stack`` cuts one example per layer that has anything in front of
it. The loss is binary cross-entropy on the shape over the covered pixels. The
classical floor it replaces is the convex hull of the visible part."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from bunraku.decompose.learned.inputs import to_input
from bunraku.decompose.learned.net import _block, _coords

SIZE = 128
#: The crop is the visible box, made square, grown by this fraction of its side on every
#: side: hidden parts continue past what is visible (hair behind the head).
CONTEXT = 0.25
IN_CHANNELS = 5  # premultiplied visible RGB, visible, covered-in-front
WIDTHS = (16, 32, 48, 64)
MIN_VISIBLE_PX = 64  # in canvas pixels: smaller layers are left as they are
ALPHA_SOLID = 0.5


class CompletionNet(nn.Module):
    """(B, 5, S, S) float in [0, 1] -> (B, 1, S, S) shape logits."""

    def __init__(self, widths: tuple[int, ...] = WIDTHS):
        super().__init__()
        self.widths = tuple(widths)
        self.down = nn.ModuleList()
        cin = IN_CHANNELS + 2
        for w in widths:
            self.down.append(_block(cin, w))
            cin = w + 2
        self.up = nn.ModuleList(_block(w + w_skip + 2, w_skip)
                                for w_skip, w in zip(reversed(widths[:-1]), reversed(widths[1:])))
        self.head = nn.Conv2d(widths[0], 1, 1)

    def arch(self) -> dict:
        return {"kind": "completion", "widths": list(self.widths)}

    @classmethod
    def from_arch(cls, arch: dict) -> CompletionNet:
        if arch.get("kind") != "completion":
            raise ValueError(f"kind {arch.get('kind')!r} is not 'completion'")
        return cls(tuple(arch["widths"]))

    def trainable_state(self) -> dict[str, torch.Tensor]:
        return dict(self.state_dict())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = (x - 0.5) / 0.25
        skips = []
        for i, block in enumerate(self.down):
            h = block(torch.cat([h, _coords(h)], dim=1))
            if i < len(self.down) - 1:
                skips.append(h)
                h = F.max_pool2d(h, 2)
        for block, skip in zip(self.up, reversed(skips)):
            h = F.interpolate(h, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            h = block(torch.cat([h, skip, _coords(skip)], dim=1))
        return self.head(h)


def crop_box(visible: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, side, side) canvas pixels: the square crop the network sees for a layer
    whose visible pixels are ``visible`` (H, W) bool."""
    ys, xs = np.nonzero(visible)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    side = int(np.ceil(max(x1 - x0, y1 - y0) * (1 + 2 * CONTEXT))) + 2
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    return int(round(cx - side / 2)), int(round(cy - side / 2)), side, side


def make_input(colour: np.ndarray, visible: np.ndarray, covered: np.ndarray,
               box: tuple[int, int, int, int]) -> np.ndarray:
    """(SIZE, SIZE, 5) uint8: premultiplied visible RGB, visible, covered, cut at
    ``box`` from canvas-sized ``colour`` (H, W, 3) uint8 and masks (H, W) bool."""
    v = visible.astype(np.uint8)
    planes = np.concatenate([colour * v[..., None], v[..., None] * 255,
                             covered.astype(np.uint8)[..., None] * 255], axis=2)
    return to_input(planes, box, SIZE)


def to_tensor(x: np.ndarray) -> torch.Tensor:
    """(B, S, S, C) uint8 -> (B, C, S, S) float in [0, 1]."""
    return torch.from_numpy(x).float().div(255.0).permute(0, 3, 1, 2).contiguous()


def predict(net: CompletionNet, colour: np.ndarray, visible: np.ndarray, covered: np.ndarray
            ) -> np.ndarray:
    """Where the layer continues behind ``covered``: (H, W) bool canvas pixels, only
    inside ``covered``."""
    h, w = visible.shape
    box = crop_box(visible)
    x = to_tensor(make_input(colour, visible, covered, box)[None])
    with torch.inference_mode():
        out = net(x)
    bx, by, bs, _ = box
    up = F.interpolate(out, size=(bs, bs), mode="bilinear", align_corners=False)[0, 0]
    x0, y0, x1, y1 = max(bx, 0), max(by, 0), min(bx + bs, w), min(by + bs, h)
    shape = np.zeros((h, w), bool)
    shape[y0:y1, x0:x1] = (up[y0 - by:y1 - by, x0 - bx:x1 - bx] > 0).numpy()
    return shape & covered


def stack_planes(stack) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each layer of a ``LayerStack`` (back to front) on the canvas: (RGB (H, W, 3) uint8,
    alpha (H, W) float in [0, 1])."""
    from bunraku.decompose.crop import place_on_canvas

    out = []
    for l in stack.layers:
        c = place_on_canvas(l.texture, l.box, stack.width, stack.height)
        out.append((c[..., :3], c[..., 3] / 255.0))
    return out


def layer_cases(stack) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Per layer with something in front and enough visible pixels: (true colour (H, W, 3)
    uint8, visible, covered, true shape (H, W) bool), canvas pixels. ``covered`` is what
    the layers in front hide; the truly hidden pixels are ``shape & covered``."""
    planes = stack_planes(stack)
    solid = [a >= ALPHA_SOLID for _, a in planes]
    covered = np.zeros((stack.height, stack.width), bool)
    cases = []
    for (rgb, _), shape in zip(reversed(planes), reversed(solid)):
        visible = shape & ~covered
        if visible.sum() >= MIN_VISIBLE_PX and covered.any():
            cases.append((rgb, visible, covered.copy(), shape))
        covered |= shape
    return cases[::-1]


def samples_from_stack(stack) -> tuple[np.ndarray, np.ndarray]:
    """Training examples of a ground-truth stack: (X (N, S, S, 5) uint8 inputs,
    Y (N, S, S) uint8 true shape, 0 or 255)."""
    xs, ys = [], []
    for rgb, visible, covered, shape in layer_cases(stack):
        box = crop_box(visible)
        x = make_input(rgb, visible, covered, box)
        if not (x[..., 4] > 0).any():
            continue
        xs.append(x)
        ys.append(to_input(shape.astype(np.uint8) * 255, box, SIZE, nearest=True, fill=0))
    if not xs:
        return np.zeros((0, SIZE, SIZE, IN_CHANNELS), np.uint8), np.zeros((0, SIZE, SIZE), np.uint8)
    return np.stack(xs), np.stack(ys)


def completion_loss(out: torch.Tensor, shape: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of the shape logits ``out`` (B, 1, S, S) against the true
    shape (B, S, S) in {0, 1}, over the pixels covered in front (``x`` (B, 5, S, S)
    channel 4): elsewhere the shape is known."""
    covered = x[:, 4] > 0.5
    if not covered.any():
        return out.sum() * 0
    return F.binary_cross_entropy_with_logits(out[:, 0][covered], shape[covered])
