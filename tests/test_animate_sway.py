"""Hair sway for made rigs (``bunraku.animate.sway``): tracks that bend each hair layer
about its root, and the physics3.json the Cubism export then writes for them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bunraku.animate.sway import SWAY, SWAY_PARAMS, with_hair_sway
from bunraku.example import example_psd_path
from bunraku.pipeline import animate, prepare


@pytest.fixture(scope="module")
def made():
    return animate(prepare(example_psd_path()))


def test_every_hair_layer_bends_about_its_root(made):
    hair = [l for l in made.layers if l.cls in SWAY_PARAMS]
    assert hair
    by_layer = {(t.layer, t.parameter): t for t in made.tracks}
    for l in made.layers:
        for pid in set(SWAY_PARAMS.values()):
            t = by_layer.get((l.id, pid))
            assert (t is not None) == (SWAY_PARAMS.get(l.cls) == pid), (l.name, pid)
    for l in hair:
        t = by_layer[(l.id, SWAY_PARAMS[l.cls])]
        v = l.mesh.vertices
        root, tip = v[:, 1] == v[:, 1].min(), v[:, 1] == v[:, 1].max()
        assert t.keys.tolist() == [-1.0, 0.0, 1.0]
        assert not t.offsets[:, root].any() and not t.offsets[:, :, 1].any()  # roots stay; sideways only
        h = float(v[:, 1].max() - v[:, 1].min())
        np.testing.assert_allclose(t.offsets[2][tip, 0], SWAY * h, rtol=1e-5)
        np.testing.assert_array_equal(t.offsets[0], -t.offsets[2])
    ids = {p.id: p for p in made.parameters}
    assert all((ids[pid].min, ids[pid].default, ids[pid].max) == (-1, 0, 1) for pid in {t.parameter for t in made.tracks}
               if pid.startswith("ParamHair"))


def test_a_rigs_own_sway_is_kept_and_it_can_be_left_out(made):
    assert with_hair_sway(made) is made  # the sway parameters already have tracks
    bare = animate(prepare(example_psd_path()), sway=False)
    assert not any(t.parameter.startswith("ParamHair") for t in bare.tracks)


def test_the_cubism_export_swings_the_hair_by_physics(made, tmp_path):
    from bunraku.export.cubism import export_cubism
    from bunraku.export.verify import verify

    res = export_cubism(made, tmp_path / "me")
    phys = json.loads((tmp_path / "me" / "me.physics3.json").read_text())
    outs = sorted(s["Output"][0]["Destination"]["Id"] for s in phys["PhysicsSettings"])
    assert outs == sorted({SWAY_PARAMS[l.cls] for l in made.layers if l.cls in SWAY_PARAMS})
    assert all({i["Source"]["Id"] for i in s["Input"]} >= {"ParamAngleX"} for s in phys["PhysicsSettings"])
    model3 = json.loads((tmp_path / "me" / res.model3).read_text())
    assert model3["FileReferences"]["Physics"] == "me.physics3.json"
    rep = verify(made, (tmp_path / "me" / res.moc3).read_bytes(), n_random=20)
    assert max(rep.rest.max_px, rep.keys.max_px, rep.random.max_px) < 0.01


def test_the_pendulum_swings_after_a_head_turn_and_settles():
    """``pendulum_sway`` (the preview's and the viewer's hair physics): still until the
    head moves; a turn at once swings each sway parameter nearly its whole range the other
    way (measured 0.95 / 0.96 / 0.97) and it settles within 2 s (1.03 / 1.27 / 1.65 s)."""
    from bunraku.animate.sway import PENDULUM_HZ, pendulum_sway

    head = np.concatenate([np.zeros(5), np.ones(300)])
    out = pendulum_sway(head, 60.0)
    assert set(out) == set(PENDULUM_HZ)
    for pid, v in out.items():
        assert not v[:5].any()
        after = np.abs(v[5:])
        assert after.max() >= 0.8 and v[5 + int(np.argmax(after))] < 0, pid  # left behind: the other way
        assert (np.nonzero(after > 0.05 * after.max())[0].max() + 1) / 60.0 <= 2.0, pid


def test_the_preview_turns_the_head_and_the_hair_follows():
    from bunraku.example import example_psd_path
    from bunraku.pipeline import animate, prepare, preview_values

    rig = animate(prepare(example_psd_path()))
    vals = preview_values(rig)
    turn = [v for v in vals if v["ParamAngleX"] > 0 and any(v[p] != 0 for p in ("ParamHairFront", "ParamHairBack"))]
    assert len(turn) >= 30
    assert vals[-1]["ParamAngleX"] == 0
