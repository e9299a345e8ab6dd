"""pose() against hand-computed values, and the Rig's invariants."""

import numpy as np
import pytest

from bunraku.rig import Canvas, Layer, Mesh, Parameter, Rig, RigError, Track, pose, validate
from bunraku.rig.parameters import VOCAB_8, VOCAB_24, canonical_id
from bunraku.rig.pose import UnknownParameterError
from bunraku.rig.taxonomy import CLASSES, SUBCLASSES, class_of, matches, mirror_subclass


def tiny_rig() -> Rig:
    """Two layers of 2 vertices; A is moved by X (keys -10, 0, 10) and Y (keys 0, 1)."""
    c = Canvas(200, 100)
    tex = np.full((4, 4, 4), 255, np.uint8)
    mk = lambda: Mesh([[0.0, 0.0], [0.5, 0.25]], np.zeros((0, 3)), [[0, 0], [1, 1]])
    a = Layer("A", "A", "face/skin", tex, (0, 0, 4, 4), mk())
    b = Layer("B", "B", "hair/front", tex, (0, 0, 4, 4), mk(), opacity=0.5)
    x_off = np.array([[[-0.2, 0.0], [-0.4, 0.0]], [[0, 0], [0, 0]], [[0.1, 0.0], [0.3, 0.1]]])
    y_off = np.array([[[0, 0], [0, 0]], [[0.0, 0.5], [0.0, 1.0]]])
    return Rig(
        c, [a, b],
        [Parameter("X", -10, 0, 10), Parameter("Y", 0, 0, 1), Parameter("Z", -1, 0, 1)],
        [
            Track("A", "X", [-10, 0, 10], x_off),
            Track("A", "Y", [0, 1], y_off),
            Track("B", "Y", [0, 1], np.zeros((2, 2, 2)), opacity=[0.5, 1.0], draw_order=[1, -1]),
        ],
    )


def test_rest_is_the_mesh():
    r = tiny_rig()
    p = pose(r)
    np.testing.assert_allclose(p.vertices[0], [[0, 0], [0.5, 0.25]])
    np.testing.assert_allclose(p.opacity, [1.0, 0.5])
    assert p.order.tolist() == [0, 1]


def test_at_keys_between_keys_and_clamped():
    r = tiny_rig()
    np.testing.assert_allclose(pose(r, {"X": 10}).vertices[0], [[0.1, 0.0], [0.8, 0.35]], atol=1e-7)
    # between 0 and 10 at t = 0.25: a quarter of the +10 offsets
    np.testing.assert_allclose(pose(r, {"X": 2.5}).vertices[0], [[0.025, 0.0], [0.575, 0.275]], atol=1e-7)
    # between -10 and 0 at t = 0.5 (segment [-10, 0]): half of the -10 offsets
    np.testing.assert_allclose(pose(r, {"X": -5}).vertices[0], [[-0.1, 0.0], [0.3, 0.25]], atol=1e-7)
    # clamped beyond the last key
    np.testing.assert_allclose(pose(r, {"X": 99}).vertices[0], pose(r, {"X": 10}).vertices[0])
    np.testing.assert_allclose(pose(r, {"X": -99}).vertices[0], pose(r, {"X": -10}).vertices[0])


def test_two_parameters_add():
    r = tiny_rig()
    v = pose(r, {"X": 10, "Y": 0.5}).vertices[0]
    np.testing.assert_allclose(v, [[0.1, 0.25], [0.8, 0.85]], atol=1e-6)


def test_opacity_and_draw_order_tracks():
    r = tiny_rig()
    p = pose(r, {"Y": 1})
    np.testing.assert_allclose(p.opacity, [1.0, 1.0])
    assert p.order.tolist() == [1, 0]  # B's draw order went from 1 to -1: now behind A
    assert pose(r, {"Y": 0.25}).opacity[1] == pytest.approx(0.625)


def test_unknown_parameter():
    with pytest.raises(UnknownParameterError, match="'Nope'"):
        pose(tiny_rig(), {"Nope": 1})


def test_validate_catches_broken_rigs():
    r = tiny_rig()
    validate(r)
    r.tracks[0].keys = np.array([-10, 10, 0], np.float32)
    with pytest.raises(RigError, match="strictly increasing"):
        validate(r)
    r = tiny_rig()
    r.layers[0].cls = "hair/everything"
    with pytest.raises(RigError, match="taxonomy"):
        validate(r)
    r = tiny_rig()
    r.layers[0].mesh.triangles = np.array([[0, 1, 2]], np.int32)
    with pytest.raises(RigError, match="out of range"):
        validate(r)


def test_taxonomy_and_vocabularies():
    assert len(CLASSES) == 8 and len(SUBCLASSES) == 32
    assert {class_of(s) for s in SUBCLASSES} == set(CLASSES)
    assert mirror_subclass("eyes/iris_l") == "eyes/iris_r" and mirror_subclass("hair/front") == "hair/front"
    assert matches("torso/garment", "torso") and matches("torso/garment", "torso/garment")
    assert not matches("torso/garment", "arms")
    assert VOCAB_24[:8] == VOCAB_8
    assert canonical_id("PARAM_ANGLE_X") == "ParamAngleX" and canonical_id("PARAM_TERE") == "ParamCheek"
