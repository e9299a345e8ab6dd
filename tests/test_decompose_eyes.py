"""Eyes rebuilt from their pixels (bunraku.decompose.eyes) and the flat example's blink."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bunraku.decompose.crop import crop_to_alpha, place_on_canvas
from bunraku.decompose.eyes import assemble_eyes
from bunraku.decompose.stack import LayerStack, StackLayer

SKIN = (250, 220, 200)


def _drawn_eye(size=(120, 160)) -> tuple[np.ndarray, np.ndarray]:
    """(the illustration RGBA, the eye's own pixels): a face with one eye drawn as an
    artist would, white ellipse, purple iris with a dark pupil and a highlight, a dark
    upper lid line and a brow."""
    h, w = size
    img = np.zeros((h, w, 4), np.uint8)
    img[..., :3], img[..., 3] = SKIN, 255
    eye = np.zeros((h, w), np.uint8)
    cv2.ellipse(eye, (80, 64), (34, 18), 0, 0, 360, 1, -1)
    img[eye > 0, :3] = (255, 255, 255)
    iris = np.zeros((h, w), np.uint8)
    cv2.circle(iris, (80, 64), 14, 1, -1)
    iris &= eye
    img[iris > 0, :3] = (130, 70, 190)
    cv2.circle(img, (80, 66), 6, (60, 30, 90, 255), -1)  # pupil
    cv2.circle(img, (75, 58), 3, (255, 255, 255, 255), -1)  # highlight
    cv2.ellipse(img, (80, 64), (36, 20), 0, 195, 345, (40, 30, 40, 255), 4)  # upper lid
    cv2.ellipse(img, (80, 30), (26, 8), 0, 200, 340, (70, 50, 60, 255), 3)  # brow
    drawn = (np.abs(img[..., :3].astype(int) - SKIN).sum(-1) > 0)
    return img, drawn


def _stack(img: np.ndarray, eye_px: np.ndarray) -> LayerStack:
    """A segmenter's mixed answer: the face holds everything but a blob around the eye,
    which comes as one 'iris' layer holding the whole eye and some skin."""
    h, w = eye_px.shape
    blob = cv2.dilate(eye_px.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    face = img.copy()
    face[blob, 3] = 0
    eye = np.zeros_like(img)
    eye[blob] = img[blob]
    layers = []
    for name, cls, rgba in (("face", "face/skin", face), ("eye", "eyes/iris_l", eye)):
        tex, box = crop_to_alpha(rgba)
        layers.append(StackLayer(name, cls, tex, box))
    return LayerStack(w, h, layers, decomposed=True)


def _composite(stack: LayerStack) -> np.ndarray:
    out = np.zeros((stack.height, stack.width, 3))
    for l in stack.layers:
        p = place_on_canvas(l.texture, l.box, stack.width, stack.height).astype(float)
        a = p[..., 3:] / 255.0
        out = p[..., :3] * a + out * (1 - a)
    return np.round(out).astype(np.uint8)


def test_a_mixed_eye_comes_back_as_white_iris_lash_and_brow():
    img, eye_px = _drawn_eye()
    stack = _stack(img, eye_px)
    out, notes = assemble_eyes(stack)
    assert notes == []
    classes = [l.cls for l in out.layers]
    assert classes == ["face/skin", "eyes/white_l", "eyes/iris_l", "eyes/lash_l", "eyes/brow_l"]
    # the illustration is unchanged at rest
    np.testing.assert_array_equal(_composite(out), img[..., :3])
    planes = {l.name: place_on_canvas(l.texture, l.box, out.width, out.height) for l in out.layers}
    white, iris = planes["eye white (left)"][..., 3] > 0, planes["iris (left)"][..., 3] > 0
    lash = planes["upper lash (left)"][..., 3] > 0
    # the white continues under the whole iris (so the rig can clip the iris to it)
    assert (iris & ~white).sum() == 0
    # the pupil and the highlight are the iris's own
    assert iris[66, 80] and iris[58, 75]
    # the lid is ink, above the eye's middle; the brow is not a lid
    assert lash.any() and np.nonzero(lash)[0].max() < 64
    assert not lash[22:30].any()
    # the face is skin under the eye now: a shut eye shows skin
    face = planes["face"]
    assert (face[..., 3][eye_px] == 255).all()
    under = face[..., :3][eye_px].astype(int)
    assert np.abs(under - SKIN).max() <= 2


def test_an_eye_without_a_white_is_kept_and_said():
    img, eye_px = _drawn_eye()
    img[eye_px & (img[..., :3].min(-1) > 240), :3] = (130, 70, 190)  # the white painted over
    stack = _stack(img, eye_px)
    out, notes = assemble_eyes(stack)
    assert out is stack
    assert len(notes) == 1 and notes[0].startswith("left eye: no eye white")


def test_stacks_it_cannot_read_come_back_unchanged():
    img, eye_px = _drawn_eye()
    stack = _stack(img, eye_px)
    no_face = LayerStack(stack.width, stack.height, stack.layers[1:])
    assert assemble_eyes(no_face) == (no_face, [])
    clipped = LayerStack(stack.width, stack.height,
                         [stack.layers[0], StackLayer("eye", "eyes/iris_l", stack.layers[1].texture,
                                                      stack.layers[1].box, masks=(0,))])
    assert assemble_eyes(clipped) == (clipped, [])


def test_the_flat_example_shuts_both_eyes():
    """The built-in example as one flat PNG, through Stage 1 and Stage 2 as ``bunraku
    rig`` runs them: both eyes are rebuilt, and at EyeOpen = 0 nothing of the irises
    shows (the iris layers change under 5 % of the pixels they change at rest)."""
    from bunraku.decompose.learned.infer import shipped_weights

    if shipped_weights() is None:
        pytest.skip("no shipped decomposer weights")
    import dataclasses

    from bunraku.example import example_flat_png_path
    from bunraku.pipeline import animate, prepare
    from bunraku.render import Renderer

    prepared = prepare(example_flat_png_path())
    assert prepared.stage1
    assert not any(n.endswith("kept as segmented") for n in prepared.notes)
    rig = animate(prepared)
    for side, param in (("l", "ParamEyeLOpen"), ("r", "ParamEyeROpen")):
        irises = {l.id for l in rig.layers if l.cls == f"eyes/iris_{side}"}
        assert irises and all(rig.layer(i).masks for i in irises)
        hidden = dataclasses.replace(rig, layers=[dataclasses.replace(l, opacity=0.0) if l.id in irises else l
                                                  for l in rig.layers])
        seen = []
        for values in ({}, {param: 0.0}):
            a, b = Renderer(rig, 512), Renderer(hidden, 512)
            try:
                seen.append(int((np.abs(a.render(values, (255, 255, 255)).astype(int)
                                        - b.render(values, (255, 255, 255)).astype(int)).max(-1) > 2).sum()))
            finally:
                a.release()
                b.release()
        assert seen[0] > 100
        assert seen[1] <= 0.05 * seen[0]
