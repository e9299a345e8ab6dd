"""What VTube Studio reads from a Cubism export, on a rig made from the built-in PSD
(``docs/vtube-studio.md``): the files, the groups its auto-blink and lip sync use,
standard parameter ids for its auto-setup, display names, an idle motion that loops
without a jump, and texture pages it accepts."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from bunraku.cubism.core import CubismModel
from bunraku.example import example_psd_path
from bunraku.export.cubism import export_cubism
from bunraku.pipeline import animate, prepare
from bunraku.rig.parameters import STANDARD


def test_a_made_rig_exports_what_vtube_studio_reads(tmp_path):
    rig = animate(prepare(example_psd_path()))
    res = export_cubism(rig, tmp_path / "me")
    root = tmp_path / "me"
    model3 = json.loads((root / res.model3).read_text())
    refs = model3["FileReferences"]
    assert (root / refs["Moc"]).is_file() and not list(root.glob("*.vtube.json"))  # VTS writes its own
    for rel in refs["Textures"]:
        side = Image.open(root / rel).size
        assert side[0] == side[1] and side[0] & (side[0] - 1) == 0 and side[0] <= 8192
    groups = {g["Name"]: g["Ids"] for g in model3["Groups"]}
    assert groups["EyeBlink"] == ["ParamEyeLOpen", "ParamEyeROpen"] and groups["LipSync"] == ["ParamMouthOpenY"]
    ids = CubismModel.from_file(root / res.moc3).parameter_ids
    assert set(ids) <= set(STANDARD) and {"ParamAngleX", "ParamEyeLOpen", "ParamMouthOpenY"} <= set(ids)
    cdi = json.loads((root / refs["DisplayInfo"]).read_text())
    assert {p["Id"] for p in cdi["Parameters"]} == set(ids) and all(p["Name"] for p in cdi["Parameters"])
    (idle,) = refs["Motions"]["Idle"]
    motion = json.loads((root / idle["File"]).read_text())
    for c in motion["Curves"]:
        seg = np.asarray(c["Segments"], float)
        assert seg[1] == seg[-1], c["Id"]  # first value = last value: no jump when the app loops it
        assert c["Id"] in ids


def test_hair_swings_after_a_head_turn_and_settles_in_the_official_framework(tmp_path):
    """The export's physics3.json stepped by the official framework (live2d-py's
    ``UpdatePhysics``, 60 steps a second): the head turns 30° at once and holds; every
    hair sway parameter swings (measured peaks 1.0 / 1.0 / 0.94 of its range for front /
    side / back) and settles (to within 5 % of its peak in 0.83 / 0.92 / 1.13 s)."""
    import pytest

    from bunraku.animate.sway import SWAY_PARAMS
    from bunraku.cubism.official_render import OfficialRendererUnavailable, physics_official

    rig = animate(prepare(example_psd_path()))
    res = export_cubism(rig, tmp_path / "me")
    sway = sorted(set(SWAY_PARAMS.values()) & {p.id for p in rig.parameters})
    assert sway
    turn, frames = 30, 360
    try:
        track = physics_official(tmp_path / "me" / res.model3, {"ParamAngleX": [0.0] * turn + [30.0] * (frames - turn)},
                                 sway)
    except OfficialRendererUnavailable as e:
        pytest.skip(f"official Cubism framework unavailable here: {e}")
    for pid in sway:
        v = track[pid]
        assert np.abs(v[:turn]).max() < 1e-6  # still before the turn
        peak = np.abs(v[turn:]).max()
        assert peak >= 0.3, (pid, peak)
        moving = np.nonzero(np.abs(v[turn:]) > 0.05 * peak)[0]
        assert (moving.max() + 1) / 60.0 <= 3.0, pid  # settled within 3 s
