"""The built-in example: shipped files are what the code draws, and they are usable."""

import numpy as np
from PIL import Image
from psd_tools import PSDImage

from bunraku.example import build_example_rig, example_flat_png_path, example_psd_path, write_example_files
from bunraku.rig import pose
from bunraku.rig.parameters import VOCAB_8


def test_layers_and_tracks():
    rig = build_example_rig()
    assert 15 <= len(rig.layers) <= 25
    classes = {l.cls.split("/")[0] for l in rig.layers}
    assert classes >= {"hair", "face", "eyes", "mouth", "torso", "arms", "lower_body", "head_accessory"}
    assert [p.id for p in rig.parameters] == list(VOCAB_8)
    moved = {t.parameter for t in rig.tracks}
    assert moved == set(VOCAB_8)
    # textures carry a transparent margin and soft (anti-aliased) edges
    for l in rig.layers:
        a = l.texture[..., 3]
        assert a[0].max() == 0 and a[-1].max() == 0 and a[:, 0].max() == 0 and a[:, -1].max() == 0
    soft = sum(((l.texture[..., 3] > 0) & (l.texture[..., 3] < 255)).sum() for l in rig.layers)
    assert soft > 1000


def test_motions_make_sense():
    rig = build_example_rig()
    ids = [l.id for l in rig.layers]
    rest = pose(rig)
    turned = pose(rig, {"ParamAngleX": 30})
    dx = lambda lid: float(np.mean(turned.vertices[ids.index(lid)][:, 0] - rest.vertices[ids.index(lid)][:, 0]))
    assert dx("hair_front") > dx("face") > 0 > dx("hair_back")  # parallax of a head turn
    assert np.allclose(turned.vertices[ids.index("leg_l")], rest.vertices[ids.index("leg_l")])
    closed = pose(rig, {"ParamEyeLOpen": 0})
    h = lambda p, lid: np.ptp(p.vertices[ids.index(lid)][:, 1])
    assert h(closed, "eye_white_l") < 0.2 * h(rest, "eye_white_l")
    assert np.allclose(closed.vertices[ids.index("eye_white_r")], rest.vertices[ids.index("eye_white_r")])


def test_shipped_psd_and_png_are_regenerated_identically(tmp_path):
    write_example_files(tmp_path)
    assert (tmp_path / "example.psd").read_bytes() == example_psd_path().read_bytes()
    assert (tmp_path / "example.png").read_bytes() == example_flat_png_path().read_bytes()


def test_psd_layers_match_rig():
    rig = build_example_rig()
    psd = PSDImage.open(example_psd_path())
    names = [l.name for l in psd.descendants() if not l.is_group()]
    assert names == [l.name for l in rig.layers]
    with Image.open(example_flat_png_path()) as im:
        assert im.size == (480, 640) and im.mode == "RGBA"
