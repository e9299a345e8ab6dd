"""A small U-Net: RGB image -> per-pixel logits over the 32 taxonomy subclasses plus
background. Used at 128 x 128 (``dataset.INPUT``) on the character's alpha box, with
the alpha and x, y coordinate channels (CoordConv) so that position priors come cheap."""

from __future__ import annotations

import torch
from torch import nn
import torch.nn.functional as F

IN_CHANNELS = 6  # premultiplied RGB, alpha, x, y
WIDTHS = (8, 16, 32, 48)  # sized for minutes of training on 2 shared CPU cores


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


class SegNet(nn.Module):
    """Input (B, in_channels, H, W) float in [0, 1], H and W multiples of
    2^(len(widths) - 1); output (B, n_labels, H, W) logits."""

    def __init__(self, n_labels: int, in_channels: int, widths: tuple[int, ...] = WIDTHS):
        super().__init__()
        self.widths = tuple(widths)
        self.n_labels = n_labels
        self.in_channels = in_channels
        self.down = nn.ModuleList()
        cin = in_channels
        for w in widths:
            self.down.append(_block(cin, w))
            cin = w
        self.up = nn.ModuleList()
        for w_skip, w in zip(reversed(widths[:-1]), reversed(widths[1:])):
            self.up.append(_block(w + w_skip, w_skip))
        self.head = nn.Conv2d(widths[0], n_labels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = (x - 0.5) / 0.25
        skips = []
        for i, block in enumerate(self.down):
            x = block(x)
            if i < len(self.down) - 1:
                skips.append(x)
                x = F.max_pool2d(x, 2)
        for block, skip in zip(self.up, reversed(skips)):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        return self.head(x)


def make_input(x: torch.Tensor) -> torch.Tensor:
    """(B, S, S, 4) uint8 straight-alpha RGBA -> (B, 6, S, S) float: premultiplied RGB,
    alpha, and the pixel's x and y in [0, 1] across the input square."""
    x = x.float() / 255.0
    a = x[..., 3:4]
    b, s = x.shape[0], x.shape[1]
    ramp = (torch.arange(s, dtype=torch.float32) + 0.5) / s
    xx = ramp.view(1, 1, s, 1).expand(b, s, s, 1)
    yy = ramp.view(1, s, 1, 1).expand(b, s, s, 1)
    return torch.cat([x[..., :3] * a, a, xx, yy], dim=3).permute(0, 3, 1, 2).contiguous()
