"""The pull-push fill of hidden pixels."""

from __future__ import annotations

import numpy as np

from bunraku.decompose.fill import pull_push


def test_fill_keeps_known_pixels_and_is_smooth_across_a_hole():
    # dark on the left, light on the right, a 40 px hole between them
    h, w = 48, 64
    values = np.zeros((h, w, 3))
    values[:, 40:] = 255.0
    known = np.ones((h, w), bool)
    known[:, 12:52] = False
    out = pull_push(values, known)
    np.testing.assert_array_equal(out[known], values[known])
    hole = out[:, 12:52, 0]
    assert hole.min() >= 0.0 and hole.max() <= 255.0
    assert hole[:, -1].mean() - hole[:, 0].mean() > 100  # a ramp from one side to the other
    # no flat squares with steps between them: every neighbour differs by little
    assert np.abs(np.diff(hole, axis=1)).max() < 30 and np.abs(np.diff(hole, axis=0)).max() < 30


def test_fill_of_odd_sizes_one_channel_and_nothing_known():
    rng = np.random.default_rng(0)
    values = rng.uniform(0, 1, (7, 13, 1))
    known = rng.uniform(size=(7, 13)) > 0.7
    out = pull_push(values, known)
    assert out.shape == values.shape and np.isfinite(out).all()
    np.testing.assert_array_equal(out[known], values[known])
    assert (out >= values[known].min() - 1e-9).all() and (out <= values[known].max() + 1e-9).all()
    np.testing.assert_array_equal(pull_push(values, np.zeros((7, 13), bool)), 0.0)
