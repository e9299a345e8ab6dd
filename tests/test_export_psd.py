"""PSD export: psd-tools reads it back; the decompose PSD path re-imports it."""

from __future__ import annotations

import numpy as np
import pytest
from psd_tools import PSDImage

from bunraku.decompose.psd import load_psd
from bunraku.errors import UserError
from bunraku.example import example_bundle_path
from bunraku.export.psd import export_psd
from bunraku.rig import load


@pytest.fixture(scope="module")
def example():
    return load(example_bundle_path())


@pytest.fixture(scope="module")
def psd_path(example, tmp_path_factory):
    return export_psd(example, tmp_path_factory.mktemp("psd") / "example.psd")


def test_layers_read_back(example, psd_path):
    psd = PSDImage.open(psd_path)
    assert psd.size == (example.canvas.width, example.canvas.height)
    assert psd.pil_mode == "RGBA"
    pixel = [l for l in psd.descendants() if l.kind == "pixel"]
    assert [l.name for l in pixel] == [l.name for l in example.layers]
    for pl, l in zip(pixel, example.layers):
        x, y, w, h = l.box
        assert (pl.left, pl.top) == (x, y) and (pl.width, pl.height) == (w, h)
        got = np.asarray(pl.topil().convert("RGBA"))
        seen = l.texture[..., 3] > 0
        np.testing.assert_array_equal(got[..., 3], l.texture[..., 3])
        np.testing.assert_array_equal(got[seen], l.texture[seen])
    groups = {l.name for l in psd.descendants() if l.kind == "group"}
    assert groups == {n for l in example.layers for n in l.part.split("/") if n}


def test_reimport(example, psd_path):
    stack = load_psd(psd_path)
    assert [s.name for s in stack.layers] == [l.name for l in example.layers]
    for s, l in zip(stack.layers, example.layers):
        x, y, w, h = l.box
        sx, sy, sw, sh = s.box
        # the importer crops to the alpha box (plus a margin): same pixels on the canvas
        canvas_a = np.zeros((example.canvas.height + 64, example.canvas.width + 64), np.uint8)
        canvas_b = canvas_a.copy()
        canvas_a[32 + y : 32 + y + h, 32 + x : 32 + x + w] = l.texture[..., 3]
        canvas_b[32 + sy : 32 + sy + sh, 32 + sx : 32 + sx + sw] = s.texture[..., 3]
        np.testing.assert_array_equal(canvas_a, canvas_b)


def test_refuses_to_overwrite(example, psd_path):
    with pytest.raises(UserError, match="already exists"):
        export_psd(example, psd_path)
