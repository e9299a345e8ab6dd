"""Does the eye shut and the mouth open (bunraku.bench.closure)."""

from __future__ import annotations

import dataclasses

import pytest

from bunraku.bench.closure import mouth_opening_ratio, shut_iris


@pytest.fixture(scope="module")
def example():
    from bunraku.example import example_bundle_path
    from bunraku.rig import load

    return load(example_bundle_path())


def test_an_eye_that_shuts_hides_its_iris_and_one_that_does_not_shows_it(example):
    shut = shut_iris(example, size=256)
    assert set(shut) == {"ParamEyeLOpen", "ParamEyeROpen"}
    # the hand-made lids close to a line: a sliver of iris shows along it
    assert all(v is not None and v < 0.25 for v in shut.values()), shut
    open_eyes = dataclasses.replace(example, tracks=[t for t in example.tracks if t.parameter != "ParamEyeLOpen"])
    still = shut_iris(open_eyes, size=256)
    assert still["ParamEyeLOpen"] == pytest.approx(1.0, abs=0.02)
    assert still["ParamEyeROpen"] == shut["ParamEyeROpen"]
    no_iris = dataclasses.replace(example, layers=[dataclasses.replace(l, cls="face/cheek")
                                                   if l.cls.startswith("eyes/iris") else l for l in example.layers])
    assert shut_iris(no_iris, size=256) == {"ParamEyeLOpen": None, "ParamEyeROpen": None}


def test_the_mouth_opening_ratio_is_one_for_the_artist_and_zero_for_a_shut_mouth(example):
    assert mouth_opening_ratio(example, example, size=256) == 1.0
    shut = dataclasses.replace(example, tracks=[t for t in example.tracks if t.parameter != "ParamMouthOpenY"])
    assert mouth_opening_ratio(shut, example, size=256) == 0.0
    no_param = dataclasses.replace(example, parameters=[p for p in example.parameters if p.id != "ParamMouthOpenY"])
    assert mouth_opening_ratio(no_param, example, size=256) is None
