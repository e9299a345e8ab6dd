"""Fixed-size training samples for the segmentation network.

A sample is the character's alpha box cut from a render (with ``BOX_JITTER`` random
slack), scaled to fit ``INPUT`` x ``INPUT`` and centred (aspect kept), as
(INPUT, INPUT, 4) uint8 RGBA (A = the character's alpha) and (INPUT, INPUT) uint8
labels (``corpus.BACKGROUND`` off the character)."""

from __future__ import annotations

import numpy as np

from bunraku.decompose.learned.inputs import BACKGROUND, INPUT, fit_box, to_input
from bunraku.train.stage1.corpus import CorpusRig, PairRenderer, random_pose

__all__ = ["INPUT", "RENDER", "build_samples"]

RENDER = 512  # longest side of the renders the samples are cut from (px)


def build_samples(rigs: list[CorpusRig], poses: int, seed: int, progress=None
                  ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``poses`` random poses (the first at rest) per rig -> (X (N, S, S, 4) uint8,
    Y (N, S, S) uint8, character group per sample)."""
    xs, ys, groups = [], [], []
    for k, cr in enumerate(rigs):
        rng = np.random.default_rng([seed, k])
        r = PairRenderer(cr.rig, RENDER)
        try:
            for p in range(poses):
                values = cr.rig.rest_values() if p == 0 else random_pose(cr.rig, rng)
                image, labels = r(values)
                if not (image[..., 3] > 0).any():
                    continue
                box = fit_box(image[..., 3], rng)
                xs.append(to_input(image, box))
                y = to_input(labels, box, nearest=True)
                y[xs[-1][..., 3] == 0] = BACKGROUND
                ys.append(y)
                groups.append(cr.group)
        finally:
            r.release()
        if progress is not None:
            progress(cr.name)
    return np.stack(xs), np.stack(ys), groups
