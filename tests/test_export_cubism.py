"""Cubism export: the official Core reproduces bunraku's pose; files, atlases, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from bunraku.cubism.core import CubismModel
from bunraku.errors import UserError
from bunraku.example import example_bundle_path
from bunraku.export import atlas
from bunraku.export.cubism import cubism_files, export_cubism, physics3_json, unknown_parameter_warnings
from bunraku.export.moc3 import build_moc3, decimal_places
from bunraku.export.plan import plan
from bunraku.export.validate import MocInvalid, validate_moc3
from bunraku.export.verify import verify
from bunraku.rig import Canvas, Layer, Mesh, Parameter, Rig, Track, load
from bunraku.testing import synthetic_character

TOL_PX = 0.5


@pytest.fixture(scope="module")
def example():
    return load(example_bundle_path())


@pytest.fixture(scope="module")
def exported(example, tmp_path_factory):
    out = tmp_path_factory.mktemp("cubism") / "example"
    res = export_cubism(example, out)
    return out, res


def _moc(rig: Rig) -> bytes:
    return build_moc3(rig, [0] * len(rig.layers), [l.mesh.uvs for l in rig.layers])


def _assert_exact(rig: Rig, data: bytes, n_random: int = 200) -> None:
    rep = verify(rig, data, n_random=n_random)
    for c in (rep.rest, rep.keys, rep.random):
        assert c.max_px <= TOL_PX, (c.max_px, c.worst_values)
        assert c.order_mismatches == 0 and c.hidden == 0
        assert c.max_opacity < 1e-4


def test_example_exact_in_official_core(exported, example):
    out, res = exported
    data = (out / res.moc3).read_bytes()
    rep = verify(example, data, n_random=200)
    assert rep.keys.poses == 21  # every key of the 8 parameters
    for c in (rep.rest, rep.keys, rep.random):
        assert c.max_px <= TOL_PX and c.order_mismatches == 0 and c.hidden == 0
    # float32 rounding only: far below the target
    assert rep.random.max_px < 0.01


def test_example_files(exported, example):
    out, res = exported
    model3 = json.loads((out / res.model3).read_text())
    refs = model3["FileReferences"]
    assert refs["Moc"] == "example.moc3" and (out / refs["DisplayInfo"]).is_file()
    groups = {g["Name"]: g["Ids"] for g in model3["Groups"]}
    assert groups == {"EyeBlink": ["ParamEyeLOpen", "ParamEyeROpen"], "LipSync": ["ParamMouthOpenY"]}
    assert "Physics" not in refs  # the example has no hair parameters
    for rel in refs["Textures"]:
        img = np.asarray(Image.open(out / rel))
        side = img.shape[0]
        assert img.shape == (side, side, 4) and side & (side - 1) == 0 and side <= 4096
        assert rel.startswith(f"example.{side}/")
    cdi = json.loads((out / refs["DisplayInfo"]).read_text())
    assert [p["Id"] for p in cdi["Parameters"]] == [p.id for p in example.parameters]
    motion = json.loads((out / refs["Motions"]["Idle"][0]["File"]).read_text())
    ids = {c["Id"] for c in motion["Curves"]}
    assert {"ParamEyeLOpen", "ParamEyeROpen"} <= ids
    assert motion["Meta"]["CurveCount"] == len(motion["Curves"]) and motion["Meta"]["Loop"]
    segs = sum((len(c["Segments"]) - 2) // 3 for c in motion["Curves"])
    assert motion["Meta"]["TotalSegmentCount"] == segs
    validate_moc3((out / res.moc3).read_bytes(), n_textures=len(refs["Textures"]))


def test_atlas_layout(example):
    at = atlas.pack(example)
    uvs = at.uvs(example)
    for l, (a, x, y), uv in zip(example.layers, at.placement, uvs):
        img = at.images[a]
        h, w = l.texture.shape[:2]
        region = img[y : y + h, x : x + w]
        np.testing.assert_array_equal(region[..., 3], l.texture[..., 3])
        seen = l.texture[..., 3] > 0  # transparent texels take their nearest colour
        np.testing.assert_array_equal(region[seen], l.texture[seen])
        m = atlas.MARGIN
        ring = np.ones((h + 2 * m, w + 2 * m), bool)
        ring[m:-m, m:-m] = False
        assert (img[y - m : y + h + m, x - m : x + w + m][..., 3][ring] == 0).all()
        assert uv.min() >= 0 and uv.max() <= 1
    # layers never overlap, margins included
    boxes = [(a, x - atlas.MARGIN, y - atlas.MARGIN, l.texture.shape[1] + 2 * atlas.MARGIN,
              l.texture.shape[0] + 2 * atlas.MARGIN) for l, (a, x, y) in zip(example.layers, at.placement)]
    for i, (a, x, y, w, h) in enumerate(boxes):
        for b, x2, y2, w2, h2 in boxes[i + 1 :]:
            assert a != b or x + w <= x2 or x2 + w2 <= x or y + h <= y2 or y2 + h2 <= y


def test_sixty_layer_character_size_and_exactness():
    rig = synthetic_character(n_layers=60, grid=(12, 12))
    data = _moc(rig)
    assert len(data) <= 10_000_000
    _assert_exact(rig, data, n_random=60)


def _tiny(params, tracks_spec, n_layers=3) -> Rig:
    """Small quads; tracks_spec: (layer, param, keys, offsets scale, opacity, draw order)."""
    cv = Canvas(300, 200)
    layers = []
    for i in range(n_layers):
        px = np.array([[40, 40], [120, 40], [120, 120], [40, 120]], float) + 30 * i
        layers.append(Layer(f"l{i}", f"l{i}", "face/skin", np.full((80, 80, 4), 255, np.uint8),
                            (40 + 30 * i, 40 + 30 * i, 80, 80),
                            Mesh(cv.to_frame(px), [[0, 1, 2], [0, 2, 3]], [[0, 0], [1, 0], [1, 1], [0, 1]])))
    rng = np.random.default_rng(1)
    tracks = [Track(f"l{li}", pid, keys, rng.normal(0, s, (len(keys), 4, 2)), op, do)
              for li, pid, keys, s, op, do in tracks_spec]
    return Rig(cv, layers, params, tracks)


def test_opacity_and_draw_order_tracks():
    params = [Parameter("ParamAngleX", -30, 0, 30), Parameter("ParamEyeLOpen", 0, 1, 1)]
    rig = _tiny(params, [
        (0, "ParamAngleX", [-30, 0, 30], 0.05, None, [0, 0, 2.5]),  # l0 moves to the front
        (1, "ParamEyeLOpen", [0, 1], 0.02, [0.0, 1.0], None),
        (2, "ParamAngleX", [-30, 30], 0.03, None, None),
    ])
    _assert_exact(rig, _moc(rig))
    m = CubismModel.from_moc3_bytes(_moc(rig))
    m.set_parameters({"ParamAngleX": 30, "ParamEyeLOpen": 0.5})
    m.update()
    d = m.drawables()
    assert d[1].opacity == pytest.approx(0.5)
    assert np.argsort([x.render_order for x in d]).tolist() == [1, 2, 0]


def test_core_traps():
    """Each of these broke an earlier writer (see docs/export.md):
    keys not covering the range (the Core hides the mesh), a value at the last key of a
    +-60 parameter (float32 overflow of the decimal places), and a value 0.0003 from a
    key 0.05 apart (the Core snaps to keys within 10**-decimal_places)."""
    params = [Parameter("ParamAngleX", -60, 0, 60), Parameter("ParamEyeLOpen", 0, 1, 1),
              Parameter("ParamBodyAngleZ", -10, 0, 10)]
    rig = _tiny(params, [
        (0, "ParamAngleX", [-60, -30, 0, 30, 60], 0.05, None, None),
        (1, "ParamEyeLOpen", [0, 0.05, 1], 0.3, None, None),
        (2, "ParamBodyAngleZ", [0, 10], 0.05, None, None),
    ])
    data = _moc(rig)
    _assert_exact(rig, data, n_random=50)
    from bunraku.export.verify import compare
    from bunraku.rig import Poser

    m, poser = CubismModel.from_moc3_bytes(data), Poser(rig)
    for v in ({"ParamAngleX": 60.0}, {"ParamEyeLOpen": 0.0003}, {"ParamBodyAngleZ": -10.0}):
        err, _, same_order, hidden = compare(rig, m, poser, v)
        assert err < 0.01 and same_order and hidden == 0, v
    assert decimal_places(-60, 60) == 5 and decimal_places(0, 1) == 6


def test_plan_uses_warps_and_stays_small(example):
    plans = plan(example)
    assert any(p.warps for p in plans)
    full = 0
    for l in example.layers:
        g = int(np.prod([t.keys.size for t in example.tracks if t.layer == l.id] or [1]))
        full += g * l.mesh.vertex_count * 2
    assert sum(p.float_count() for p in plans) < full


def test_real_imported_rig(samples_dir):
    """A real Live2D model imported through bunraku.corpus, exported, re-checked."""
    from bunraku.corpus import load_source
    from bunraku.corpus.convert import to_rig

    rig, _ = to_rig(load_source(samples_dir / "Wanko" / "Wanko.model3.json"), vocabulary=None)
    _assert_exact(rig, _moc(rig), n_random=100)


def test_round_trip_through_the_importer(exported, example):
    """Reading our .moc3 back through the Cubism 3 importer gives the same rig."""
    from bunraku.corpus import load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.export.verify import random_poses
    from bunraku.render import render
    from bunraku.rig import Poser

    out, res = exported
    back, _ = to_rig(load_source(out / res.model3), vocabulary=None)
    assert [l.id for l in back.layers] == [l.id for l in example.layers]
    assert [(p.id, p.min, p.default, p.max) for p in back.parameters] == \
        [(p.id, p.min, p.default, p.max) for p in example.parameters]
    pa, pb = Poser(example), Poser(back)
    for v in [{}] + random_poses(example, 50, seed=3):
        a, b = pa(v), pb(v)
        assert np.array_equal(a.order, b.order)
        np.testing.assert_allclose(a.opacity, b.opacity, atol=1e-4)
        for x, y in zip(a.vertices, b.vertices):
            assert np.abs(example.canvas.to_pixels(x) - back.canvas.to_pixels(y)).max() < 0.01
    ra, rb = render(example).astype(float), render(back).astype(float)
    assert np.mean((ra - rb) ** 2) < 255**2 * 1e-4  # PSNR above 40 dB


def test_physics_for_hair():
    params = [Parameter("ParamAngleX", -30, 0, 30), Parameter("ParamHairFront", -1, 0, 1)]
    rig = _tiny(params, [(0, "ParamHairFront", [-1, 0, 1], 0.05, None, None)], n_layers=1)
    phys = physics3_json(rig)
    (s,) = phys["PhysicsSettings"]
    assert s["Output"][0]["Destination"]["Id"] == "ParamHairFront"
    assert [i["Source"]["Id"] for i in s["Input"]] == ["ParamAngleX"]
    assert phys["Meta"]["PhysicsSettingCount"] == 1
    files, _ = cubism_files(rig, "hair")
    assert json.loads(files["hair.model3.json"])["FileReferences"]["Physics"] == "hair.physics3.json"


def test_errors(tmp_path, example):
    empty = Rig(Canvas(10, 10), [], [])
    with pytest.raises(UserError, match="no layers"):
        cubism_files(empty, "x")
    big = Rig(example.canvas, example.layers[:1], example.parameters)
    (h, w) = big.layers[0].texture.shape[:2]
    assert max(w, h) > 256 - 2 * atlas.MARGIN
    # a layer larger than a page is scaled down to fit it, named in a note
    at = atlas.pack(big, max_size=256, max_atlases=1)
    (note,) = at.notes
    assert f"{w}x{h} scaled down" in note and at.images[0].shape == (256, 256, 4)
    assert max(at.sizes[0]) == 256 - 2 * atlas.MARGIN
    (uv,) = at.uvs(big)
    assert uv.min() >= 0 and uv.max() <= 1
    many = Rig(example.canvas, example.layers, example.parameters)
    with pytest.raises(UserError, match="more than 1 atlases"):
        atlas.pack(many, max_size=512, max_atlases=1)
    odd = Rig(example.canvas, example.layers, example.parameters + [Parameter("MyParam", 0, 0, 1)])
    (w,) = unknown_parameter_warnings(odd)
    assert "MyParam" in w
    out = tmp_path / "m"
    export_cubism(odd, out)
    assert "MyParam" in CubismModel.from_file(out / "m.moc3").parameter_ids  # exported, not dropped
    with pytest.raises(Exception, match="already exists"):
        export_cubism(odd, out)
    export_cubism(odd, out, force=True)


def test_validator_catches_what_the_core_lets_through(example):
    data = bytearray(_moc(example))
    validate_moc3(bytes(data))
    from moc3 import Moc3

    moc = Moc3.from_bytes(bytes(data))
    moc["position_index.indices"][0] = 30000  # out of range for the first mesh
    with pytest.raises(MocInvalid, match="triangle index"):
        validate_moc3(moc.to_bytes())
    moc = Moc3.from_bytes(bytes(data))
    lo, hi = moc["draw_order_group.max_draw_orders"][0], moc["draw_order_group.min_draw_orders"][0]
    moc["draw_order_group.max_draw_orders"], moc["draw_order_group.min_draw_orders"] = [hi], [lo]
    with pytest.raises(MocInvalid, match="draw_order_group"):
        validate_moc3(moc.to_bytes())
    moc = Moc3.from_bytes(bytes(data))
    moc["art_mesh.keyform_counts"][0] += 1
    with pytest.raises(MocInvalid, match="keyforms"):
        validate_moc3(moc.to_bytes())
    moc = Moc3.from_bytes(bytes(data))
    moc["art_mesh.texture_indices"][0] = 3
    with pytest.raises(MocInvalid, match="texture index"):
        validate_moc3(moc.to_bytes(), n_textures=1)


def test_deterministic(example):
    a, _ = cubism_files(example, "x")
    b, _ = cubism_files(example, "x")
    assert a == b


def test_the_idle_blink_shuts_the_eye_at_zero_not_at_its_minimum():
    """Real rigs such as several corpus models let ParamEyeLOpen run on to -0.5; the
    idle blink stops at 0, the shut eye, and stays inside ranges that do not hold 0."""
    import dataclasses

    from bunraku.example import build_example_rig
    from bunraku.export.cubism import idle_motion3_json

    base = build_example_rig()
    for lo, want in ((-0.5, 0.0), (0.0, 0.0), (0.2, 0.2)):
        params = [dataclasses.replace(p, min=lo) if p.id in ("ParamEyeLOpen", "ParamEyeROpen") else p
                  for p in base.parameters]
        motion = idle_motion3_json(dataclasses.replace(base, parameters=params))
        for c in motion["Curves"]:
            if c["Id"] in ("ParamEyeLOpen", "ParamEyeROpen"):
                values = c["Segments"][1::3]
                assert min(values) == want and max(values) == 1.0
        # a loop without a jump: every curve ends where it starts, at the motion's duration
        for c in motion["Curves"]:
            seg = c["Segments"]
            assert seg[1] == seg[-1] and seg[0] == 0 and seg[-2] == motion["Meta"]["Duration"], c["Id"]
