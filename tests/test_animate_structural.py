"""Gaze, brows, breath and body lean built from classes (``bunraku.animate.structural``):
what a made rig gets, and how the built keyposes compare with a real artist's."""

from __future__ import annotations

import dataclasses

import numpy as np

from bunraku.animate.structural import BROW_Y, GAZE_X, STRUCTURAL_PARAMS, with_structural_keyposes
from bunraku.rig.model import validate
from bunraku.rig.pose import pose


def _example():
    from bunraku.example import example_psd_path
    from bunraku.pipeline import prepare
    from bunraku.recognize import label_rig

    prepared = prepare(example_psd_path())
    rig, _ = label_rig(prepared.rig, "names")
    return rig, prepared.static


def _extent(rig, p, cls):
    pts = np.concatenate([p.vertices[i] for i, l in enumerate(rig.layers) if l.cls == cls])
    return pts.min(0), pts.max(0)


def test_a_made_rig_looks_raises_its_brows_and_breathes():
    rig, static = _example()
    out = with_structural_keyposes(rig, static)
    validate(out)
    assert [p.id for p in out.parameters if p.id in STRUCTURAL_PARAMS] == list(STRUCTURAL_PARAMS)
    rest = pose(out, {})
    for side in "lr":
        w0, w1 = _extent(out, rest, f"eyes/white_{side}")
        i0, i1 = _extent(out, rest, f"eyes/iris_{side}")
        for q in (-1.0, 1.0):
            looked = pose(out, {"ParamEyeBallX": q})
            j0, j1 = _extent(out, looked, f"eyes/iris_{side}")
            np.testing.assert_allclose(j0[0] - i0[0], q * GAZE_X * (w1 - w0)[0], atol=1e-6)
            # inside the white it was drawn in: the clip never has to cut it
            assert w0[0] <= j0[0] and j1[0] <= w1[0]
            np.testing.assert_array_equal(_extent(out, looked, f"eyes/white_{side}")[0], w0)
        up = pose(out, {"ParamEyeBallY": 1.0})
        assert _extent(out, up, f"eyes/iris_{side}")[0][1] < i0[1]
    face = _extent(out, rest, "face/skin")
    raised = pose(out, {"ParamBrowLY": 1.0})
    b0 = _extent(out, rest, "eyes/brow_l")[0]
    np.testing.assert_allclose(_extent(out, raised, "eyes/brow_l")[0][1] - b0[1],
                               -BROW_Y * (face[1][1] - face[0][1]), atol=1e-6)
    np.testing.assert_array_equal(_extent(out, raised, "eyes/brow_r")[0], _extent(out, rest, "eyes/brow_r")[0])
    breath = pose(out, {"ParamBreath": 1.0})
    for i, l in enumerate(out.layers):
        d = breath.vertices[i] - rest.vertices[i]
        if l.id in static or l.cls.startswith("lower_body/"):
            assert not d.any()
        elif l.cls.split("/")[0] in ("hair", "face", "eyes", "mouth"):
            assert (d[:, 1] < 0).all() and not d[:, 0].any()


def test_tracks_a_rig_has_are_left_alone():
    rig, static = _example()
    once = with_structural_keyposes(rig, static)
    assert with_structural_keyposes(once, static) == once
    gaze_only = dataclasses.replace(once, tracks=[t for t in once.tracks if t.parameter == "ParamEyeBallX"])
    again = with_structural_keyposes(gaze_only, static)
    assert [t for t in again.tracks if t.parameter == "ParamEyeBallX"] == gaze_only.tracks


def test_built_gaze_and_brows_point_where_an_artists_do(samples_dir):
    """On koharu the built keyposes move the artist's moving vertices the artist's way
    (direction cosine, the paper's metric; 1.00 for each measured)."""
    from bunraku.animate.data import character_from_rig
    from bunraku.bench.stage2 import evaluate, summarise
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.recognize import label_rig
    from bunraku.train.baselines import Structural

    (model,) = find_models(samples_dir / "koharu")
    rig, _ = to_rig(load_source(model), max_size=512)
    rig, _ = label_rig(rig, "names")
    c = character_from_rig(rig, "koharu", np.zeros((len(rig.layers), 0), np.float32))
    per = summarise(evaluate(Structural(), [c]))["per_param"]
    for p in ("ParamEyeBallX", "ParamBrowLY", "ParamBrowRY", "ParamBodyAngleY"):
        assert per[p]["cos"] >= 0.9, (p, per.get(p))
