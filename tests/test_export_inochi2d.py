"""Inochi2D export (.inp, INP1) read back by the strict reader."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from bunraku.errors import UserError
from bunraku.example import example_bundle_path
from bunraku.export.inochi2d import InpError, export_inochi2d, inp_bytes, read_inp
from bunraku.export.verify import random_poses
from bunraku.render.textures import premultiply, quantize8
from bunraku.rig import Canvas, Layer, Mesh, Parameter, Poser, Rig, load


@pytest.fixture(scope="module")
def example():
    return load(example_bundle_path())


@pytest.fixture(scope="module")
def puppet(example):
    return read_inp(inp_bytes(example, "example"))


def test_container_and_counts(example, puppet):
    doc = puppet.doc
    assert doc["meta"]["version"] == "1.0-alpha" and doc["meta"]["name"] == "example"
    assert doc["physics"] == {"pixelsPerMeter": 1000, "gravity": 9.8}
    assert len(puppet.parts) == len(example.layers) == len(puppet.textures)
    for part, l in zip(puppet.parts, example.layers):
        stored = puppet.textures[part["textures"][0]]
        np.testing.assert_array_equal(stored, quantize8(premultiply(l.texture)))
        # premultiplied, as Inochi2D blends: a fully transparent texel is zero, colour <= alpha
        assert not stored[stored[..., 3] == 0].any() and (stored[..., :3] <= stored[..., 3:4]).all()
        assert len(part["mesh"]["indices"]) == 3 * l.mesh.triangle_count
    # back to front: inox2d draws the highest zsort first
    z = [p["zsort"] for p in puppet.parts]
    assert z == sorted(z, reverse=True)
    assert [p["name"] for p in doc["param"]] == [p.id for p in example.parameters]
    moved = {(t.layer, t.parameter) for t in example.tracks}
    n_deform = sum(1 for p in doc["param"] for b in p["bindings"] if b["param_name"] == "deform")
    assert n_deform == len(moved)
    for p in doc["param"]:
        ax = p["axis_points"][0]
        # two Y points, each value repeated along Y: inox2d evaluates a single one to NaN
        assert ax[0] == 0.0 and ax[-1] == 1.0 and p["axis_points"][1] == [0.0, 1.0]
        for b in p["bindings"]:
            assert len(b["values"]) == len(ax) and len(b["isSet"]) == len(ax)
            assert all(r[0] == r[1] for r in b["values"]) and all(r == [True, True] for r in b["isSet"])


def test_round_trip_vertices(example, puppet):
    poser = Poser(example)
    centre = np.array([example.canvas.width / 2, example.canvas.height / 2])
    for v in [{}] + random_poses(example, 30, seed=5):
        got = puppet.vertices(v)
        for g, e in zip(got, poser(v).vertices):
            assert np.abs(g + centre - example.canvas.to_pixels(e)).max() < 1e-3


def test_reader_is_strict(example):
    data = inp_bytes(example)
    with pytest.raises(InpError, match="magic"):
        read_inp(b"XXXXXXXX" + data[8:])
    (n,) = struct.unpack_from(">I", data, 8)
    doc = json.loads(data[12 : 12 + n])
    b = next(b for p in doc["param"] for b in p["bindings"])
    b["values"] = b["values"][:-1]
    payload = json.dumps(doc).encode()
    with pytest.raises(InpError, match="Mismatched X value count"):
        read_inp(data[:8] + struct.pack(">I", len(payload)) + payload + data[12 + n :])
    with pytest.raises(InpError, match="TEX_SECT"):
        read_inp(data[: 12 + n] + b"NOT_TEXT" + data[12 + n + 8 :])


def test_vertex_limit():
    n = 65536
    cv = Canvas(64, 64)
    v = np.random.default_rng(0).uniform(-0.5, 0.5, (n, 2))
    layer = Layer("big", "big", "face/skin", np.zeros((4, 4, 4), np.uint8), (0, 0, 4, 4),
                  Mesh(v, [[0, 1, 2]], np.zeros((n, 2))))
    rig = Rig(cv, [layer], [Parameter("ParamAngleX", -30, 0, 30)])
    with pytest.raises(UserError, match="65535"):
        inp_bytes(rig)
    with pytest.raises(UserError, match="no layers"):
        inp_bytes(Rig(cv, [], []))


def test_export_file(tmp_path, example):
    p = export_inochi2d(example, tmp_path / "example.inp")
    assert read_inp(p.read_bytes()).parts
    with pytest.raises(UserError, match="already exists"):
        export_inochi2d(example, p)
    export_inochi2d(example, p, force=True)


def test_opacity_tracks_multiply_exactly():
    """Inochi2D multiplies opacity bindings: one opacity track per layer is exact, for a
    layer visible at rest and for one hidden at rest."""
    from bunraku.rig import Track

    cv = Canvas(100, 100)
    quad = Mesh([[-.2, -.2], [.2, -.2], [.2, .2], [-.2, .2]], [[0, 1, 2], [0, 2, 3]],
                [[0, 0], [1, 0], [1, 1], [0, 1]])
    layers = [Layer(f"l{i}", f"l{i}", "eyes/white_l", np.full((8, 8, 4), 255, np.uint8),
                    (46, 46, 8, 8), quad, opacity=o) for i, o in enumerate((0.8, 0.0))]
    params = [Parameter("ParamEyeLOpen", 0, 1, 1)]
    tracks = [Track("l0", "ParamEyeLOpen", [0, 1], np.zeros((2, 4, 2)), opacity=[0.0, 0.8]),
              Track("l1", "ParamEyeLOpen", [0, 1], np.zeros((2, 4, 2)), opacity=[1.0, 0.0])]
    rig = Rig(cv, layers, params, tracks)
    pup = read_inp(inp_bytes(rig))
    poser = Poser(rig)
    for v in (0.0, 0.25, 0.6, 1.0):
        np.testing.assert_allclose(pup.opacities({"ParamEyeLOpen": v}),
                                   poser({"ParamEyeLOpen": v}).opacity, atol=1e-9)


# -- clipping masks ------------------------------------------------------------------------


def _quad_layer(cv: Canvas, lid: str, box, alpha: float = 1.0, **kw) -> Layer:
    """A layer of one opaque quad (texture alpha ``alpha``) at canvas box ``box``."""
    x, y, w, h = box
    corners = cv.to_frame(np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]], np.float64))
    tex = np.full((h, w, 4), 200, np.uint8)
    tex[..., 3] = round(255 * alpha)
    return Layer(lid, lid, "face/skin", tex, box,
                 Mesh(corners, [[0, 1, 2], [0, 2, 3]], [[0, 0], [1, 0], [1, 1], [0, 1]]), **kw)


def _masked_rig() -> Rig:
    from bunraku.rig.model import validate

    cv = Canvas(64, 64)
    rig = Rig(cv, [
        _quad_layer(cv, "skin", (16, 16, 32, 32)),
        _quad_layer(cv, "hidden", (8, 8, 16, 16), opacity=0.0),  # a mask layer hidden at rest
        _quad_layer(cv, "iris", (20, 20, 24, 24), masks=("skin",)),
        _quad_layer(cv, "shade", (12, 12, 40, 40), masks=("skin", "hidden"), mask_inverted=True),
    ], [Parameter("ParamAngleX", -30, 0, 30)])
    validate(rig)
    return rig


def test_masks_point_to_their_mask_layers_parts():
    rig = _masked_rig()
    pup = read_inp(inp_bytes(rig))
    uuid = [p["uuid"] for p in pup.parts]
    assert pup.parts[0]["masks"] == [] and pup.parts[1]["masks"] == []
    assert pup.parts[2]["masks"] == [{"source": uuid[0], "mode": "Mask"}]
    assert pup.parts[3]["masks"] == [{"source": uuid[0], "mode": "DodgeMask"},
                                     {"source": uuid[1], "mode": "DodgeMask"}]
    assert pup.masks() == [[], [], [(0, "Mask")], [(0, "DodgeMask"), (1, "DodgeMask")]]
    # one threshold on every part: Inochi2D reads the source's, inox2d the masked part's
    assert {p["mask_threshold"] for p in pup.parts} == {0.5}
    # the hidden mask layer: enabled (Inochi2D masks with it whatever its opacity), invisible
    assert pup.parts[1]["enabled"] is True and pup.parts[1]["opacity"] == 0.0
    np.testing.assert_array_equal(pup.opacities(), [1.0, 0.0, 1.0, 1.0])


def test_a_rig_without_masks_writes_none(example, puppet):
    # the example clips its two irises to their whites; every other part is unmasked
    masked = {l.name for l in example.layers if l.masks}
    assert sorted(masked) == ["Iris L", "Iris R"]
    assert all((p["masks"] != []) == (p["name"] in masked) for p in puppet.parts)
    assert {p["mask_threshold"] for p in puppet.parts} == {0.5}
    import dataclasses

    bare = dataclasses.replace(example, layers=[dataclasses.replace(l, masks=()) for l in example.layers])
    assert all(p["masks"] == [] for p in read_inp(inp_bytes(bare, "bare")).parts)


def test_reader_refuses_broken_masks():
    data = inp_bytes(_masked_rig())
    (n,) = struct.unpack_from(">I", data, 8)

    def with_masks(masks) -> bytes:
        doc = json.loads(data[12 : 12 + n])
        doc["nodes"]["children"][2]["masks"] = masks
        payload = json.dumps(doc).encode()
        return data[:8] + struct.pack(">I", len(payload)) + payload + data[12 + n :]

    read_inp(with_masks([{"source": 1000, "mode": "Mask"}]))
    with pytest.raises(InpError, match="not a Part"):
        read_inp(with_masks([{"source": 4242, "mode": "Mask"}]))
    with pytest.raises(InpError, match="not a Part"):  # the root node is no drawable
        read_inp(with_masks([{"source": 1, "mode": "Mask"}]))
    with pytest.raises(InpError, match="mask mode"):
        read_inp(with_masks([{"source": 1000, "mode": "Inverted"}]))
    with pytest.raises(InpError, match="masks itself"):
        read_inp(with_masks([{"source": 1002, "mode": "Mask"}]))
    with pytest.raises(InpError, match="listed twice"):
        read_inp(with_masks([{"source": 1000, "mode": "Mask"}] * 2))


def test_a_real_models_masks(samples_dir):
    """Mao (a Live2D sample) clips 27 drawables, five inverted, four by several masks, one
    by a drawable hidden at rest: each Part lists its mask layers' Parts in order."""
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig

    (model,) = find_models(samples_dir / "Mao")
    rig, _ = to_rig(load_source(model), max_size=256)
    assert sum(bool(l.masks) for l in rig.layers) >= 20
    assert any(l.mask_inverted for l in rig.layers) and any(len(l.masks) > 1 for l in rig.layers)
    pup = read_inp(inp_bytes(rig))
    uuids = {p["uuid"] for p in pup.parts}
    modes = [[("DodgeMask" if l.mask_inverted else "Mask")] * len(l.masks) for l in rig.layers]
    assert pup.masks() == [list(zip(m, md)) for m, md in zip(rig.mask_indices(), modes)]
    assert all(m["source"] in uuids for p in pup.parts for m in p["masks"])
    faded = {t.layer for t in rig.tracks if t.opacity is not None}
    hidden = [i for i, l in enumerate(rig.layers) if l.opacity == 0 and l.id not in faded]
    used = {m for ms in rig.mask_indices() for m in ms}
    assert used & set(hidden)  # a mask drawable hidden at rest, kept as a mask layer
    for i in hidden:
        assert pup.parts[i]["enabled"] and pup.parts[i]["opacity"] == 0.0
    np.testing.assert_allclose(pup.opacities(), Poser(rig)({}).opacity, atol=1e-6)
