"""The pixel score of Stage 2 (``bunraku.bench.pixels``): the fraction of the artist's
pixel change a displacement field reproduces, on a real model (izumi from the shared
samples, real textures and meshes) and on hand-made key lists."""

from __future__ import annotations

import numpy as np
import pytest

from bunraku.bench.pixels import KeyRenderer, PixelKey, evaluate_pixels, group_of, summarise_pixels
from bunraku.train import baselines as B


@pytest.fixture(scope="module")
def izumi(samples_dir):
    from bunraku.animate.data import character_from_rig
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig

    (model,) = find_models(samples_dir / "izumi")
    rig, _ = to_rig(load_source(model), max_size=256)
    c = character_from_rig(rig, "izumi", np.zeros((len(rig.layers), 4), np.float32))
    return rig, c


def _vertex_only(rig, param):
    """Whether every track of canonical ``param`` moves vertices only (no opacity or
    draw-order change the vertices cannot reproduce)."""
    from bunraku.rig.parameters import canonical_id

    ts = [t for t in rig.tracks if canonical_id(t.parameter) == param]
    return all(t.opacity is None and t.draw_order is None for t in ts)


def test_the_artists_own_field_scores_one_and_standing_still_zero(izumi):
    rig, c = izumi
    kr = KeyRenderer(rig, size=256)
    try:
        scored = 0
        for r in c.records:
            own = kr.score(c.name, r, r.offsets)
            if own is None:
                continue
            scored += 1
            assert kr.score(c.name, r, np.zeros_like(r.offsets)).score == 0.0
            if _vertex_only(rig, r.param):
                assert own.score == 1.0 and own.sq_err == 0.0, r.param
            # The turn the wrong way round is worse than standing still.
            if r.param == "ParamAngleX":
                assert kr.score(c.name, r, -r.offsets).score < 0.0
        assert scored >= 8
    finally:
        kr.release()


def test_oracles_rank_as_their_freedom(izumi):
    rig, c = izumi
    preds = {"zero": B.ZeroMotion(), "rigid": B.TranslationOracle(), "ffd3": B.FFDOracle(3)}
    s = {n: summarise_pixels(k) for n, k in evaluate_pixels(preds, [c], {c.name: rig}, size=256).items()}
    assert s["zero"]["score_mean"] == 0.0
    assert 0.0 < s["rigid"]["score_mean"] < s["ffd3"]["score_mean"] <= 1.0
    assert s["rigid"]["key_psnr"] > s["zero"]["key_psnr"]
    assert {"head", "body", "blink", "mouth"} <= set(s["ffd3"]["per_group"])


def test_a_rig_of_other_vertices_is_refused(izumi):
    import dataclasses

    rig, c = izumi
    with pytest.raises(ValueError, match="not the character's"):
        evaluate_pixels({"zero": B.ZeroMotion()}, [c], {c.name: dataclasses.replace(rig, layers=rig.layers[1:])})
    from bunraku.rig.pose import pose

    kr = KeyRenderer(rig, size=64)
    try:
        p = pose(rig)
        with pytest.raises(ValueError, match="vertex counts"):
            kr._r.render_pose(type(p)(p.vertices[1:], p.opacity, p.order))
    finally:
        kr.release()


def test_summary_is_per_character_then_over_characters():
    keys = [PixelKey("a", "ParamAngleX", 1.0, 1.0, 100, 0.0, 100),
            PixelKey("a", "ParamEyeLOpen", -1.0, 0.0, 100, 255.0**2 * 300, 100),
            PixelKey("b", "ParamAngleX", 1.0, 0.4, 100, 255.0**2 * 3, 100)]
    s = summarise_pixels(keys)
    assert s["score_mean"] == pytest.approx((0.5 + 0.4) / 2)
    assert s["per_group"]["head"] == {"score": pytest.approx(0.7), "characters": 2}
    assert s["per_group"]["blink"] == {"score": 0.0, "characters": 1}
    # a: an error of 300 squared peaks over 2 frames x 100 pixels x 3 channels
    assert s["per_character"]["a"]["key_psnr"] == pytest.approx(10 * np.log10(600 / 300))
    assert s["per_character"]["b"]["key_psnr"] == pytest.approx(10 * np.log10(300 / 3))
    assert group_of("ParamBodyAngleZ") == "body" and group_of("ParamBrowLY") == "other"
