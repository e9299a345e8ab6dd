"""Face features ride the face on a head turn (bunraku.animate.follow)."""

from __future__ import annotations

import numpy as np

from bunraku.animate.follow import face_follow, riders


def _grid(x0, y0, x1, y1, n=5):
    xs, ys = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    v = np.stack([xs.ravel(), ys.ravel()], 1)
    tris = []
    for r in range(n - 1):
        for c in range(n - 1):
            a = r * n + c
            tris += [(a, a + 1, a + n), (a + 1, a + n + 1, a + n)]
    return v, np.array(tris)


def _character():
    """A face skin square, an eye inside it, a hair lock outside it (frame units)."""
    face, ft = _grid(-0.5, -0.5, 0.5, 0.5)
    eye, et = _grid(-0.3, -0.1, -0.1, 0.0, 3)
    hair, ht = _grid(0.6, -0.5, 0.8, 0.5, 3)
    vertices = np.concatenate([face, eye, hair])
    starts = np.cumsum([0, len(face), len(eye), len(hair)])
    return vertices, starts, ["face/skin", "eyes/iris_l", "hair/side_l"], [ft, et, ht]


def test_riders_are_the_features_on_the_skin():
    v, s, cls, tris = _character()
    assert riders(v, s, cls, tris) == ([0], [1])
    assert riders(v, s, ["torso/body"] + cls[1:], tris) == ([], [])


def test_a_rider_takes_the_skin_field_on_head_turns_only():
    v, s, cls, tris = _character()
    rng = np.random.default_rng(0)
    # the skin turns by an affine map (exact under barycentric interpolation); the eye
    # and the lock drift on their own
    a = np.array([[0.02, -0.05], [0.05, 0.01]])
    off = rng.normal(0, 0.02, (len(v), 2)).astype(np.float32)
    off[s[0]:s[1]] = v[s[0]:s[1]] @ a.T + [0.01, 0.0]
    out, blink = face_follow(v, s, cls, tris, [("ParamAngleZ", off), ("ParamEyeLOpen", off)])
    np.testing.assert_allclose(out[s[1]:s[2]], v[s[1]:s[2]] @ a.T + [0.01, 0.0], atol=1e-6)
    np.testing.assert_array_equal(out[s[0]:s[1]], off[s[0]:s[1]])
    np.testing.assert_array_equal(out[s[2]:], off[s[2]:])  # not on the face
    np.testing.assert_array_equal(blink, off)
    assert out is not off and blink is not off
    assert face_follow(v, s, cls, tris, []) == []
