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
