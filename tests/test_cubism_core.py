"""The ctypes binding to the official Cubism Core (bunraku.cubism.core)."""

from __future__ import annotations

import numpy as np
import pytest

from bunraku.cubism.core import CoreError, CubismModel, core_version, latest_moc_version
from bunraku.export.moc3 import build_moc3
from bunraku.rig import Canvas, Layer, Mesh, Parameter, Rig, Track


def _quad_rig() -> Rig:
    """One 4-vertex layer on a 200x100 canvas, moved by ParamAngleX."""
    cv = Canvas(200, 100)
    px = np.array([[20, 10], [120, 10], [120, 60], [20, 60]], np.float64)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    layer = Layer("quad", "quad", "face/skin", np.full((50, 100, 4), 200, np.uint8), (20, 10, 100, 50),
                  Mesh(cv.to_frame(px), [[0, 1, 2], [0, 2, 3]], uv))
    off = np.zeros((3, 4, 2), np.float32)
    off[0, :, 0], off[2, :, 0] = -0.1, 0.1
    return Rig(cv, [layer], [Parameter("ParamAngleX", -30, 0, 30)],
               [Track("quad", "ParamAngleX", [-30, 0, 30], off)])


def test_core_version():
    assert core_version().count(".") == 2
    assert latest_moc_version() >= 1


def test_frames_of_a_written_moc():
    """Vertices come back in canvas pixels y down, UVs in image space v down."""
    rig = _quad_rig()
    uvs = [np.array([[0.1, 0.2], [0.6, 0.2], [0.6, 0.7], [0.1, 0.7]])]
    m = CubismModel.from_moc3_bytes(build_moc3(rig, [0], uvs))
    assert m.consistent and m.moc_version == 1
    assert m.canvas_info.size == (200.0, 100.0)
    assert m.canvas_info.origin == (100.0, 50.0) and m.canvas_info.pixels_per_unit == 100.0
    assert m.parameter_ids == ["ParamAngleX"]
    assert m.parameter_min.tolist() == [-30] and m.parameter_max.tolist() == [30]
    assert m.parameter_keys[0].tolist() == [-30, 0, 30]
    (d,) = m.drawables()
    expect = rig.canvas.to_pixels(rig.layers[0].mesh.vertices)
    np.testing.assert_allclose(d.vertices, expect, atol=1e-3)
    np.testing.assert_allclose(d.uvs, uvs[0], atol=1e-6)
    assert d.indices.shape == (2, 3) and d.indices.max() == 3
    assert d.visible and d.opacity == 1.0 and d.texture_index == 0 and d.masks == []
    m.set_parameters({"ParamAngleX": 15})
    m.update()
    # 0.05 frame units = 5 px on this canvas (scale 100 px per unit)
    np.testing.assert_allclose(m.vertices_px()[0][:, 0], expect[:, 0] + 5.0, atol=1e-3)
    with pytest.raises(KeyError):
        m.set_parameters({"ParamNope": 1})


def test_rejects_garbage():
    with pytest.raises(CoreError):
        CubismModel.from_moc3_bytes(b"not a moc3 file at all" * 4)
    data = bytearray(build_moc3(_quad_rig(), [0], [np.zeros((4, 2))]))
    data[0x40:0x48] = b"\xff" * 8  # break the section offset table
    with pytest.raises(CoreError):
        CubismModel.from_moc3_bytes(bytes(data))


@pytest.mark.parametrize("model", ["Haru/Haru.moc3", "Hiyori/Hiyori.moc3", "Ren/Ren.moc3"])
def test_official_samples(samples_dir, model):
    """Live2D's own models (moc3 versions 1, 3, 6) load; fields are consistent."""
    m = CubismModel.from_file(samples_dir / model)
    assert m.consistent
    assert "ParamAngleX" in m.parameter_ids
    assert all(np.all(np.diff(k) > 0) for k in m.parameter_keys)
    assert np.all(m.parameter_min <= m.parameter_default) and np.all(m.parameter_default <= m.parameter_max)
    d = m.drawables()
    assert len(d) == m.drawable_count == len(set(x.id for x in d))
    w, h = m.canvas_info.size
    for x in d:
        assert x.indices.size == 0 or x.indices.max() < len(x.vertices)
        assert np.all((x.uvs > -1e-3) & (x.uvs < 1 + 1e-3))
        assert -1 <= x.parent_part_index < len(m.part_ids)
    rest = np.concatenate([x.vertices for x in d])
    # the model lies on its canvas (a margin for parts drawn outside)
    assert rest[:, 0].min() > -0.5 * w and rest[:, 0].max() < 1.5 * w
    assert rest[:, 1].min() > -0.5 * h and rest[:, 1].max() < 1.5 * h
    # ranks among drawables and (moc3 version 6) offscreen targets, so unique, not dense
    assert len({x.render_order for x in d}) == len(d)
    m.set_parameters({"ParamAngleX": 30})
    m.update()
    moved = np.concatenate(m.vertices_px())
    assert np.abs(moved - rest).max() > 10  # the head turns
    m.reset_parameters()
    m.update()
    np.testing.assert_allclose(np.concatenate(m.vertices_px()), rest, atol=1e-6)
    ops = m.part_opacities
    m.set_part_opacities({0: 0.25})
    assert m.part_opacities[0] == 0.25 and len(ops) == len(m.part_ids)
