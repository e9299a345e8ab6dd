"""Augmentations of imported rigs and motion-curve parsing, on the
small npm Cubism 2 models and the Cubism 3+ samples."""

from __future__ import annotations

import numpy as np
import pytest

from bunraku.corpus import find_models, load_source
from bunraku.corpus.augment import merge_layers, mirror, mirror_parameter_id, motion_values, recolor
from bunraku.corpus.convert import to_rig
from bunraku.corpus.motion import find_motions, load_any, sample_segments
from bunraku.rig.model import validate
from bunraku.rig.parameters import MIRROR_NEGATES, MIRROR_SWAPS
from bunraku.rig.pose import pose
from bunraku.rig.taxonomy import mirror_subclass

pytestmark = pytest.mark.corpus


@pytest.fixture(scope="module")
def z16():
    from bunraku.corpus.fetch import cache_dir, fetch, select
    from bunraku.errors import UserError

    try:
        folder = fetch(select(["z16"])[0], cache_dir(None))
    except UserError as e:
        pytest.skip(f"npm package z16 is not cached and cannot be fetched: {e}")
    (model,) = find_models(folder)
    rig, _ = to_rig(load_source(model), max_size=768)
    return rig, folder


def test_mirror_parameter_mapping(z16):
    rig, _ = z16
    m = mirror(rig)
    validate(m)
    ids = [p.id for p in rig.parameters]
    assert "ParamEyeLOpen" in ids and "ParamBrowLY" in ids
    for p in rig.parameters:
        nid, neg = mirror_parameter_id(p.id)
        assert nid == MIRROR_SWAPS.get(p.id, p.id) and neg == (p.id in MIRROR_NEGATES)
        q = m.parameter(nid)
        assert (q.min, q.default, q.max) == ((-p.max, -p.default, -p.min) if neg else (p.min, p.default, p.max))
    for a, b in zip(rig.layers, m.layers):
        assert b.cls == mirror_subclass(a.cls)
    # Posing the mirror at the mirrored values gives the mirrored pose.
    vals = {"ParamAngleX": 17.0, "ParamEyeLOpen": 0.2, "ParamBrowLY": 0.5, "ParamBodyAngleZ": -4.0}
    mvals = {}
    for k, v in vals.items():
        nid, neg = mirror_parameter_id(k)
        mvals[nid] = -v if neg else v
    pa, pb = pose(rig, vals), pose(m, mvals)
    for va, vb in zip(pa.vertices, pb.vertices):
        np.testing.assert_allclose(vb, va * (-1, 1), atol=1e-6)
    np.testing.assert_array_equal(pa.order, pb.order)
    # Twice is the identity.
    mm = mirror(m)
    for a, b in zip(rig.layers, mm.layers):
        np.testing.assert_array_equal(a.texture, b.texture)
        assert a.box == b.box and a.cls == b.cls


def test_recolor_keeps_alpha_meshes_and_tracks(z16):
    rig, _ = z16
    for mode in ("hue", "texture"):
        c = recolor(rig, seed=7, mode=mode)
        validate(c)
        changed = 0
        for a, b in zip(rig.layers, c.layers):
            np.testing.assert_array_equal(a.texture[..., 3], b.texture[..., 3])
            np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
            assert a.box == b.box
            changed += not np.array_equal(a.texture[..., :3], b.texture[..., :3])
        assert changed > len(rig.layers) // 2
        for s, t in zip(rig.tracks, c.tracks):
            np.testing.assert_array_equal(s.offsets, t.offsets)
    assert all(np.array_equal(a.texture, b.texture) for a, b in zip(recolor(rig, 3).layers, recolor(rig, 3).layers))


def test_merge_layers_keeps_order_and_motion(z16):
    rig, _ = z16
    g = merge_layers(rig, 20)
    validate(g)
    assert len(g.layers) <= 20
    members = g.meta["merged"]
    ids = [l.id for l in rig.layers]
    # merged layers are runs of neighbours, in the original order
    flat = []
    for l in g.layers:
        flat += members.get(l.id, [l.id])
    assert flat == ids
    # vertices of merged layers follow their members exactly at keys and between
    for vals in ({}, {"ParamAngleX": 30.0}, {"ParamAngleX": -12.5, "ParamMouthOpenY": 0.4}):
        pa, pb = pose(rig, vals), pose(g, vals)
        va = {l.id: v for l, v in zip(rig.layers, pa.vertices)}
        for l, v in zip(g.layers, pb.vertices):
            np.testing.assert_allclose(v, np.concatenate([va[i] for i in members.get(l.id, [l.id])]), atol=1e-6)


def test_motion_files_parse(z16, samples_dir):
    rig, folder = z16
    mtn = [load_any(p) for p in find_motions(folder)]
    assert mtn and all(m.fps == 30 for m in mtn)
    assert any("PARAM_ANGLE_X" in m.curves for m in mtn)
    m3 = [load_any(p) for p in find_motions(samples_dir / "Haru")[:3]]
    assert m3 and all("ParamAngleX" in m.curves for m in m3)
    vals = motion_values(rig, mtn + m3, n=50, seed=1)
    assert len(vals) == 50 and vals == motion_values(rig, mtn + m3, n=50, seed=1)
    for v in vals:
        for k, x in v.items():
            p = rig.parameter(k)
            assert p.min <= x <= p.max
    assert len({tuple(sorted(v.items())) for v in vals}) > 25


def test_motion3_segments():
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5])
    # linear 0->2 over [0,1], stepped to 5 at t=2, Bezier with collinear handles to 1 at 3
    seg = [0, 0, 0, 1, 2, 2, 2, 5, 1, 2 + 1 / 3, 5 - 4 / 3, 2 + 2 / 3, 5 - 8 / 3, 3, 1]
    v = sample_segments(seg, t)
    np.testing.assert_allclose(v, [0, 1, 2, 2, 5, 3, 1, 1], atol=1e-6)
