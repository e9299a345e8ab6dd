"""The GL renderer against the NumPy reference, halo-free edges, and the video writers."""

import numpy as np
import pytest
from PIL import Image

from bunraku.example import build_example_rig
from bunraku.render import Renderer, loop_values, render, render_frames, write_animation
from bunraku.render.compare import psnr
from bunraku.render.reference import render_reference
from bunraku.rig import Canvas, Layer, Mesh, Parameter, Rig


def premultiplied(img: np.ndarray) -> np.ndarray:
    f = img.astype(np.float64)
    f[..., :3] *= f[..., 3:4] / 255.0
    return f


@pytest.fixture(scope="module")
def rig():
    return build_example_rig()


@pytest.mark.parametrize(
    "values",
    [{}, {"ParamAngleX": 30, "ParamEyeLOpen": 0}, {"ParamAngleZ": -22, "ParamBodyAngleZ": 10, "ParamMouthOpenY": 1}],
    ids=["rest", "turned", "tilted"],
)
def test_gl_matches_reference(rig, values):
    size = 240  # minified 2x: exercises the mip chain
    gl = render(rig, values, size=size)
    ref = render_reference(rig, values, size=size)
    assert gl.shape == ref.shape == (240, 180, 4)
    # compare premultiplied colour (straight RGB is undefined where alpha is ~0)
    assert psnr(premultiplied(gl), premultiplied(ref), 255.0) >= 40.0
    assert psnr(gl[..., 3], ref[..., 3], 255.0) >= 40.0


def test_posing_changes_the_image(rig):
    assert psnr(render(rig, size=120), render(rig, {"ParamAngleX": 30}, size=120), 255.0) < 30


def _disc_rig(tex_size=256) -> Rig:
    yy, xx = np.mgrid[:tex_size, :tex_size] + 0.5
    r = np.hypot(xx - tex_size / 2, yy - tex_size / 2)
    tex = np.zeros((tex_size, tex_size, 4), np.uint8)  # transparent texels are black
    tex[..., :3] = 255
    tex[..., 3] = np.clip((tex_size * 0.45 - r) / (tex_size * 0.05), 0, 1) * 255
    c = Canvas(tex_size, tex_size)
    px = np.array([[0, 0], [tex_size, 0], [tex_size, tex_size], [0, tex_size]], float)
    mesh = Mesh(c.to_frame(px), [[0, 1, 2], [0, 2, 3]], [[0, 0], [1, 0], [1, 1], [0, 1]])
    return Rig(c, [Layer("disc", "disc", "face/skin", tex, (0, 0, tex_size, tex_size), mesh)], [Parameter("P", 0, 0, 1)])


@pytest.mark.parametrize("size", [256, 64, 23])
def test_no_dark_halo_on_soft_edges(size):
    img = render(_disc_rig(), size=size)
    edge = (img[..., 3] > 0) & (img[..., 3] < 255)
    assert edge.sum() > 0
    # white art over transparent black texels: a straight-alpha mip chain would darken the rim
    assert img[edge][:, :3].min() >= 250


def test_background_and_determinism(rig):
    a = render(rig, {"ParamAngleY": 12}, size=100, background=(10, 20, 30))
    b = render(rig, {"ParamAngleY": 12}, size=100, background=(10, 20, 30))
    assert np.array_equal(a, b)
    assert (a[..., 3] == 255).all()
    assert tuple(a[0, 0, :3]) == (10, 20, 30)


def test_renderer_reuse_matches_one_shot(rig):
    r = Renderer(rig, 96)
    try:
        frames = [r.render(v) for v in ({}, {"ParamAngleX": -30}, {})]
    finally:
        r.release()
    assert np.array_equal(frames[0], frames[2])
    assert np.array_equal(frames[1], render(rig, {"ParamAngleX": -30}, size=96))


def test_loop_values_reach_both_extremes(rig):
    vals = [v["ParamBodyAngleX"] for v in loop_values(rig, "ParamBodyAngleX", 24)]
    assert len(vals) == 24 and vals[0] == 0 and max(vals) == pytest.approx(10) and min(vals) == pytest.approx(-10)
    eye = [v["ParamEyeLOpen"] for v in loop_values(rig, "ParamEyeLOpen", 8)]
    assert min(eye) == pytest.approx(0) and max(eye) == pytest.approx(1)


@pytest.mark.parametrize("ext", [".gif", ".apng", ".webp", ".mp4", ".webm"])
def test_animation_writers(rig, tmp_path, ext):
    frames = render_frames(rig, loop_values(rig, "ParamAngleX", 8), size=96)
    out = write_animation(frames, tmp_path / f"loop{ext}", fps=12)
    assert out.stat().st_size > 1000
    if ext in (".gif", ".apng", ".webp"):
        with Image.open(out) as im:
            assert getattr(im, "n_frames", 1) == 8
    else:
        import imageio_ffmpeg

        gen = imageio_ffmpeg.read_frames(str(out))
        meta = next(gen)
        assert meta["size"] == (72, 96)
        assert sum(1 for _ in gen) == 8
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no temporary files left
