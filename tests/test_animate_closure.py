"""The geometric blink (``bunraku.animate.closure``): a hand-made eye, and the built-in
example's PSD rigged through ``bunraku.pipeline`` with ``blink="geometric"``."""

from __future__ import annotations

import numpy as np
import pytest

from bunraku.animate.closure import eye_closure, with_eye_closure
from bunraku.geometry import starts as starts_of


def _box(x0, y0, x1, y1, n=5):
    xs, ys = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    return np.stack([xs.ravel(), ys.ravel()], 1)


def _eye():
    """Frame units, y down: a white 0.2 wide and 0.1 tall, an iris in it, an upper lash
    along its top, a lower lash just under its bottom, and a cheek elsewhere."""
    parts = {
        "face/skin": _box(-0.5, -0.5, 0.5, 0.5),
        "eyes/white_l": _box(0.0, 0.0, 0.2, 0.1),
        "eyes/iris_l": _box(0.06, 0.01, 0.14, 0.09),
        "eyes/lash_l": _box(-0.01, -0.02, 0.21, 0.005),  # upper
        "eyes/lash_r": _box(-0.31, -0.02, -0.09, 0.005),  # the other eye's: untouched
    }
    lower = _box(0.02, 0.09, 0.18, 0.11)
    cls = list(parts) + ["eyes/lash_l"]
    verts = list(parts.values()) + [lower]
    return np.concatenate(verts), starts_of([len(v) for v in verts]), cls


def test_the_lid_comes_down_onto_the_lower_lid_and_the_white_and_iris_vanish():
    v, st, cls = _eye()
    off = eye_closure(v, st, cls, "l")
    shut = v + off
    layer = lambda i: slice(st[i], st[i + 1])  # noqa: E731
    close = v[layer(5), 1].min()  # the top of the lower lash
    for i in (1, 2):  # white and iris: every vertex on the closing line, no area left
        np.testing.assert_allclose(shut[layer(i), 1], close, atol=1e-6)
        np.testing.assert_array_equal(off[layer(i), 0], 0.0)
    upper = shut[layer(3)]
    # the white's top is flat (y = 0): the whole upper lid comes down by the top-to-closing-
    # line distance, straight down, and its lower edge lands on the line
    np.testing.assert_allclose(off[layer(3), 1], close - 0.0, atol=1e-6)
    assert upper[:, 0].tolist() == v[layer(3), 0].tolist()
    # an arched white (a lens, highest in the middle, its corners at mid-height): the lid's
    # middle comes down the whole way, its corners only from mid-height to the line
    arch = v.copy()
    w = slice(st[1], st[2])
    arch[w, 1] = 0.05 + (arch[w, 1] - 0.05) * (1 - ((arch[w, 0] - 0.1) / 0.1) ** 2)
    off2 = eye_closure(arch, st, cls, "l")[layer(3), 1]
    mid, corner = np.abs(v[layer(3), 0] - 0.1) < 1e-6, np.abs(v[layer(3), 0] - 0.1) > 0.1
    assert off2[mid].min() > 0.95 * (close - 0.0)
    np.testing.assert_allclose(off2[corner], close - 0.05, atol=1e-6)
    # the lower lid, the cheek and the other eye stay where they are
    for i in (0, 4, 5):
        assert not off[layer(i)].any()
    # with_eye_closure replaces that eye's layers and keeps the rest of a prediction
    pred = np.full_like(v, 0.003, dtype=np.float32)
    out = with_eye_closure(v, st, cls, "ParamEyeLOpen", pred)
    np.testing.assert_allclose(out[layer(1)], off[layer(1)], atol=1e-7)
    assert (out[layer(0)] == 0.003).all() and not out[layer(4)].any()  # the other eye is held still
    assert with_eye_closure(v, st, cls, "ParamAngleX", pred) is pred


def test_no_eye_no_closure():
    v, st, cls = _eye()
    assert eye_closure(v, st, ["face/skin"] * 6, "l") is None
    no_white = [c.replace("white", "brow") for c in cls]  # lashes and an iris, no white
    assert eye_closure(v, st, no_white, "l") is None
    assert eye_closure(v, st, cls, "x") is None


@pytest.mark.parametrize("blink", ["geometric", "model"])
def test_the_example_psd_shuts_its_eyes(blink):
    """The automatic rig of the built-in PSD: with the geometric blink every iris and
    white triangle has no area left at EyeOpen = 0; the model's blink leaves them open
    (the reason the geometric blink is the default)."""
    from bunraku.example import example_psd_path
    from bunraku.geometry import triangle_cross
    from bunraku.pipeline import animate, prepare
    from bunraku.rig.pose import pose

    rig = animate(prepare(example_psd_path()), blink=blink)
    rest, shut = pose(rig), pose(rig, {"ParamEyeLOpen": 0, "ParamEyeROpen": 0})
    for i, l in enumerate(rig.layers):
        if l.cls.split("/")[1].startswith(("white", "iris")):
            area = np.abs(triangle_cross(shut.vertices[i], l.mesh.triangles)).sum()
            rest_area = np.abs(triangle_cross(rest.vertices[i], l.mesh.triangles)).sum()
            if blink == "geometric":
                assert area < 1e-6 * rest_area, l.name
            else:
                assert area > 0.05 * rest_area, l.name


def test_an_eye_range_below_zero_is_keyed_shut_at_zero():
    """Some real rigs let ParamEyeLOpen run to -0.5: the made blink is keyed at 0, so the
    eye is shut at 0 (and stays shut below, where the runtime clamps to the first key)."""
    import dataclasses

    from bunraku.animate.infer import keypose_plan
    from bunraku.example import example_psd_path
    from bunraku.pipeline import animate, prepare
    from bunraku.rig.model import Parameter
    from bunraku.rig.parameters import STANDARD, VOCAB_8
    from bunraku.rig.pose import pose

    prepared = prepare(example_psd_path())  # a made rig declares no parameters: give it the 8, eyes to -0.5
    params = [Parameter(pid, -0.5 if "EyeL" in pid or "EyeR" in pid else float(STANDARD[pid].min),
                        float(STANDARD[pid].default), float(STANDARD[pid].max)) for pid in VOCAB_8]
    wide = dataclasses.replace(prepared, rig=dataclasses.replace(prepared.rig, parameters=params))
    plan = {pid: (p.min, keys) for pid, p, keys in keypose_plan(wide.rig, list(VOCAB_8))}
    assert plan["ParamEyeLOpen"] == (-0.5, [0.0]) and plan["ParamAngleX"] == (-30.0, [-30.0, 30.0])
    rig = animate(wide)
    assert {tuple(t.keys) for t in rig.tracks if t.parameter == "ParamEyeLOpen"} == {(0.0, 1.0)}
    shut, tight = pose(rig, {"ParamEyeLOpen": 0}), pose(rig, {"ParamEyeLOpen": -0.5})
    for a, b in zip(shut.vertices, tight.vertices):
        np.testing.assert_array_equal(a, b)
