"""Stage 2 on a made rig against the artist's field carried to its vertices (bunraku.bench.carried)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bunraku.bench.carried import OwnKeys, carried_character, owner_map
from bunraku.bench.stage2 import evaluate, summarise


@pytest.fixture(scope="module")
def example():
    from bunraku.example import example_bundle_path
    from bunraku.rig import load

    return load(example_bundle_path())


def test_the_artist_against_itself_scores_about_one(example):
    c = carried_character(example, example, "self")
    assert {r.param for r in c.records} >= {"ParamAngleX", "ParamEyeLOpen", "ParamMouthOpenY"}
    s = summarise(evaluate(OwnKeys(example), [c]))
    assert s["cos_mean"] > 0.95 and 0.9 < s["mag_median"] < 1.1


def test_a_rig_moving_the_wrong_way_scores_below_zero_and_a_still_one_is_not_scored(example):
    c = carried_character(example, example, "self", ["ParamAngleX"])
    backwards = dataclasses.replace(example, tracks=[dataclasses.replace(t, offsets=-t.offsets) for t in example.tracks])
    s = summarise(evaluate(OwnKeys(backwards), [c]))
    assert s["cos_mean"] < -0.9
    still = dataclasses.replace(example, tracks=[])
    zero = summarise(evaluate(OwnKeys(still), [c]))
    assert zero["mag_median"] == 0.0


def test_the_owner_is_the_front_most_drawable_shown(example):
    owner = owner_map(example)
    assert owner.shape == (example.canvas.height, example.canvas.width)
    face = next(i for i, l in enumerate(example.layers) if l.cls == "face/skin")
    x, y, w, h = example.layers[face].box
    centre = owner[y + h // 2, x + w // 2]
    assert centre >= face  # the face, or something drawn on it
    assert owner[0, 0] == -1  # the canvas corner is background


def test_another_aspect_is_refused(example):
    from bunraku.rig.model import Canvas

    squashed = dataclasses.replace(example, canvas=Canvas(example.canvas.width, example.canvas.width))
    with pytest.raises(ValueError, match="aspect"):
        carried_character(example, squashed, "x")
    assert np.isfinite(summarise(evaluate(OwnKeys(example), [carried_character(example, example, "x")]))["cos_mean"])
