"""What the Stage 1 segmentation network sees in each layer: its per-pixel class
probabilities over the whole composite (the network judges a pixel in the context of
the character), averaged over each layer's visible pixels.

The network is the learned decomposer's (``bunraku.decompose.learned``), trained on
renders of rigs; it labels a flat image, so here it is given the stack's composite, and
each layer reads the votes where it shows.
"""

from __future__ import annotations

import numpy as np

from bunraku.recognize.features import Described, _window
from bunraku.recognize.model import STEMS, stem_of

N_VOTES = len(STEMS)


def load_segnet():
    """The shipped segmentation network and its metadata, or None when none is shipped."""
    from bunraku.decompose.learned.infer import shipped_weights
    from bunraku.decompose.learned.weights import load_weights

    path = shipped_weights()
    if path is None:
        return None
    return load_weights(path)


def segnet_votes(segnet, described: Described) -> np.ndarray:
    """(L, N_VOTES) float32: per layer, the network's stem probabilities averaged over its
    visible pixels (over all its pixels where nothing of it shows); zeros without a
    network or for an empty stack."""
    L = len(described.rasters)
    out = np.zeros((L, N_VOTES), np.float32)
    comp = described.composite
    if segnet is None or L == 0 or not (comp[..., 3] > 0).any():
        return out
    import torch
    import torch.nn.functional as F

    from bunraku.decompose.learned.inputs import fit_box, to_input
    from bunraku.decompose.learned.net import make_input

    net, meta = segnet
    labels = list(meta["labels"])
    H, W = comp.shape[:2]
    box = fit_box(comp[..., 3])
    x = torch.from_numpy(to_input(comp, box, int(meta["input"]))[None])
    with torch.inference_mode():
        logits = net(make_input(x))
        bx, by, bs, _ = box
        probs = torch.softmax(F.interpolate(logits, size=(bs, bs), mode="bilinear", align_corners=False)[0], 0)
    probs = probs.numpy()
    # sum the subclasses of each stem (a side is the layer's position, not the network's)
    index = np.array([STEMS.index(stem_of(s)) for s in labels])
    stem_probs = np.zeros((N_VOTES, bs, bs), np.float32)
    np.add.at(stem_probs, index, probs[: len(labels)])
    canvas = np.zeros((N_VOTES, H, W), np.float32)
    x0, y0, x1, y1 = max(bx, 0), max(by, 0), min(bx + bs, W), min(by + bs, H)
    canvas[:, y0:y1, x0:x1] = stem_probs[:, y0 - by:y1 - by, x0 - bx:x1 - bx]
    for i, (r, vis) in enumerate(zip(described.rasters, described.visible)):
        win = _window(r, H, W)
        if win is None:
            continue
        c, s = win
        wgt = vis[s] if vis[s].sum() > 0.05 * max(float(r.alpha[s].sum()), 1e-6) else r.alpha[s]
        tot = float(wgt.sum())
        if tot > 1e-6:
            out[i] = (canvas[:, c[0], c[1]] * wgt).reshape(N_VOTES, -1).sum(axis=1) / tot
    return out
