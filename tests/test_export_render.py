"""The official Cubism renderer (live2d-py, offscreen EGL) draws our export like ours."""

from __future__ import annotations

import pytest

from bunraku.cubism.official_render import OfficialRendererUnavailable
from bunraku.example import example_bundle_path
from bunraku.export.cubism import export_cubism
from bunraku.export.verify import extreme_poses, render_psnrs
from bunraku.rig import load

TARGET_DB = 35.0


def test_official_renderer_matches_ours(tmp_path):
    rig = load(example_bundle_path())
    res = export_cubism(rig, tmp_path / "example")
    poses = [{}] + extreme_poses(rig)
    try:
        dbs = render_psnrs(rig, tmp_path / "example" / res.model3, poses)
    except OfficialRendererUnavailable as e:
        pytest.skip(f"official Cubism renderer unavailable here: {e}")
    assert len(dbs) == len(poses)
    for v, db in zip(poses, dbs):
        assert db >= TARGET_DB, (v, db)
