"""Flat-image input: checks, the character/background gate, the single-layer decomposer,
``bunraku decompose``."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from bunraku.cli import main
from bunraku.decompose import load_layer_stack
from bunraku.decompose.crop import place_on_canvas
from bunraku.decompose.flat import decompose_image
from bunraku.decompose.gate import BG_DISTANCE, gate
from bunraku.decompose.limits import MAX_PIXELS
from bunraku.decompose.single import SingleLayerDecomposer
from bunraku.errors import UserError


def _png_header_only(path: Path, w: int, h: int) -> None:
    """A PNG whose header claims w x h pixels (no pixel data: decoding would fail)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))


@pytest.fixture(scope="module")
def example_rgba() -> np.ndarray:
    from bunraku.example.files import example_flat_png_path
    return np.array(Image.open(example_flat_png_path()).convert("RGBA"))


def _over(rgba: np.ndarray, colour) -> np.ndarray:
    a = rgba[..., 3:] / 255.0
    return np.round(rgba[..., :3] * a + np.array(colour) * (1 - a)).astype(np.uint8)


@pytest.mark.parametrize("make, message", [
    (lambda p: p.write_text("hello"), "not a readable image"),
    (lambda p: Image.new("RGB", (1, 1)).save(p, "PNG"), "1x1 pixels"),
    (lambda p: _png_header_only(p, 5000, 5000), f"above the limit of {MAX_PIXELS:,}"),
    (lambda p: _png_header_only(p, 20000, 20000), "too large"),
    (lambda p: None, "no such file"),
])
def test_bad_input_is_one_line(tmp_path, make, message):
    path = tmp_path / "in.png"
    make(path)
    with pytest.raises(UserError, match=message) as e:
        decompose_image(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)


def test_nothing_to_decompose_names_the_file(tmp_path):
    path = tmp_path / "blank.png"
    Image.new("RGB", (40, 40), (200, 200, 200)).save(path)
    with pytest.raises(UserError, match=f"^{path}: no character found"):
        decompose_image(path)


def test_bad_arrays():
    with pytest.raises(UserError, match="expected an"):
        decompose_image(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(UserError, match="float values in"):
        decompose_image(np.full((4, 4, 3), 2.0))


def test_gate_on_an_opaque_illustration(example_rgba):
    flat = _over(example_rgba, (40, 90, 160))
    g = gate(np.dstack([flat, np.full(flat.shape[:2], 255, np.uint8)]))
    truth = example_rgba[..., 3] / 255.0
    iou = np.minimum(g.alpha, truth).sum() / np.maximum(g.alpha, truth).sum()
    assert iou > 0.985  # measured 0.991
    assert g.background is not None and (g.background[..., 3] == 255).all()
    # the completed background under the character is a mix of background pixels, all
    # within BG_DISTANCE of the background colour
    d = np.linalg.norm(g.background[truth == 1][:, :3].astype(float) - (40, 90, 160), axis=1)
    assert d.max() <= BG_DISTANCE and np.median(d) < 1


def test_gate_keeps_existing_alpha(example_rgba):
    g = gate(example_rgba)
    assert g.background is None
    np.testing.assert_array_equal(np.round(g.alpha * 255).astype(np.uint8), example_rgba[..., 3])


def test_gate_noisy_background_is_kept():
    rng = np.random.default_rng(0)
    noisy = np.dstack([rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
                       np.full((32, 32), 255, np.uint8)])
    g = gate(noisy)
    assert g.background is None and (g.alpha == 1).all() and "neither one colour" in g.notes[0]


def _gradient(h, w, kind):
    """(H, W, 3) float: a background that is not one colour."""
    u, v = np.meshgrid(np.linspace(0, 1, w), np.linspace(0, 1, h))
    if kind == "linear":  # sky blue at the top to pale pink at the bottom
        t = v[..., None]
        return (1 - t) * np.array([120, 170, 230]) + t * np.array([245, 215, 225])
    r2 = ((u - 0.5) ** 2 + (v - 0.5) ** 2)[..., None] / 0.5  # vignette, light in the middle
    return (1 - r2) * np.array([250, 240, 200]) + r2 * np.array([150, 110, 70])


@pytest.mark.parametrize("kind", ["linear", "vignette"])
def test_gate_on_a_gradient_background(example_rgba, kind):
    h, w = example_rgba.shape[:2]
    a = example_rgba[..., 3:] / 255.0
    flat = np.round(example_rgba[..., :3] * a + _gradient(h, w, kind) * (1 - a)).astype(np.uint8)
    g = gate(np.dstack([flat, np.full((h, w), 255, np.uint8)]))
    truth = a[..., 0]
    assert np.minimum(g.alpha, truth).sum() / np.maximum(g.alpha, truth).sum() > 0.97
    assert g.background is not None and not g.notes


def _on_a_sheet(rgba: np.ndarray, sheet=(246, 242, 232), table=(120, 80, 50)) -> np.ndarray:
    """The character on a sheet of paper turned 6° on a table, its feet over the sheet's
    lower edge: (H, W, 4) uint8 opaque."""
    h, w = rgba.shape[:2]
    ss = 4
    centre = np.array([240.0, 320.0])
    t = np.deg2rad(6)
    corners = (np.array([[70, 40], [410, 40], [410, 600], [70, 600]], np.float64) - centre) @ np.array(
        [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]).T + centre
    m = np.zeros((h * ss, w * ss), np.uint8)
    cv2.fillPoly(m, [np.round(corners * ss).astype(np.int32)], 255)
    cover = cv2.resize(m.astype(np.float64) / 255, (w, h), interpolation=cv2.INTER_AREA)[..., None]
    bg = np.array(table, np.float64) * (1 - cover) + np.array(sheet, np.float64) * cover
    a = rgba[..., 3:] / 255.0
    flat = np.round(rgba[..., :3] * a + bg * (1 - a)).astype(np.uint8)
    return np.dstack([flat, np.full((h, w), 255, np.uint8)])


def test_gate_keeps_a_sheet_of_paper_behind_the_character_static(example_rgba):
    """The paper's limitation: a sheet behind the character must not animate with it."""
    g = gate(_on_a_sheet(example_rgba))
    truth = example_rgba[..., 3] / 255.0
    assert np.minimum(g.alpha, truth).sum() / np.maximum(g.alpha, truth).sum() > 0.98  # measured 0.988
    assert len(g.notes) == 1 and "backdrop" in g.notes[0] and "#f6f2e8" in g.notes[0]
    # the static layer holds the sheet, completed under the character in its colour
    under = g.background[(truth == 1) & (np.arange(640)[:, None] < 560)][:, :3].astype(float)
    assert np.median(np.linalg.norm(under - (246, 242, 232), axis=1)) < 2
    stack = decompose_image(_on_a_sheet(example_rgba), SingleLayerDecomposer())
    assert [l.static for l in stack.layers] == [True, False]
    assert stack.layers[1].box[3] < 580  # the character alone, not the sheet's 600+ px


@pytest.mark.parametrize("shape", ["disc", "box"])
def test_gate_does_not_take_a_flat_body_for_a_sheet(shape):
    """A round mascot (not straight-edged) and a box-shaped one whose only marks are a
    face (no figure drawn over it) are characters."""
    im = np.full((512, 512, 3), 255, np.uint8)
    if shape == "disc":
        cv2.circle(im, (256, 256), 160, (120, 200, 120), -1, cv2.LINE_AA)
    else:
        cv2.rectangle(im, (100, 120), (412, 400), (120, 200, 120), -1)
    for x in (200, 312):
        cv2.circle(im, (x, 230), 22, (30, 30, 30), -1, cv2.LINE_AA)
    g = gate(np.dstack([im, np.full((512, 512), 255, np.uint8)]))
    assert not g.notes and g.alpha[256, 256] == 1


def test_gate_finds_no_backdrop_behind_a_real_character(samples_dir):
    """Rendered Live2D characters over a plain colour have no backdrop (the benchmark
    counts 0 false backdrops over all the samples, four colours, PNG and JPEG). The white
    cat is the hard case: its flat white body fills most of it, with the rest drawn on
    it; at this pose, as a JPEG over beige, a first version of the peel (no corner test,
    the convexity measured only on pixels touching the background) took it for a sheet."""
    import io

    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.render import render
    from bunraku.train.stage1.corpus import random_pose

    for folder, colour in (("Hiyori", (255, 255, 255)), ("Hiyori", (40, 90, 160)), ("tororo", (230, 200, 180))):
        (model,) = [m for m in find_models(samples_dir / folder) if m.name.endswith(".model3.json")]
        rig, _ = to_rig(load_source(model), max_size=512)
        for values in (rig.rest_values(), random_pose(rig, np.random.default_rng([7, 27]))):
            buf = io.BytesIO()
            Image.fromarray(render(rig, values, size=512, background=colour)[..., :3]).save(buf, "JPEG", quality=90)
            shot = np.array(Image.open(buf))
            assert not gate(np.dstack([shot, np.full(shot.shape[:2], 255, np.uint8)])).notes, (folder, colour)


@pytest.mark.parametrize("mode", ["L", "CMYK", "P", "RGBA", "I;16"])
def test_modes_are_handled(tmp_path, example_rgba, mode):
    flat = Image.fromarray(_over(example_rgba, (255, 255, 255)))
    im = Image.fromarray(example_rgba) if mode == "RGBA" else (
        Image.fromarray(np.asarray(flat.convert("L"), np.uint16) * 257) if mode == "I;16"
        else flat.convert(mode))
    path = tmp_path / ("in.tif" if mode in ("CMYK", "I;16") else "in.png")
    im.save(path)
    stack = decompose_image(path, SingleLayerDecomposer())
    assert (stack.width, stack.height) == flat.size
    char = [l for l in stack.layers if not l.static]
    assert len(char) == 1
    if mode == "RGBA":
        assert len(stack.layers) == 1  # transparent outside the character: no background
        got = place_on_canvas(char[0].texture, char[0].box, stack.width, stack.height)
        np.testing.assert_array_equal(got[..., 3], example_rgba[..., 3])
    else:
        assert stack.layers[0].static and stack.layers[0].box == (0, 0, *flat.size)
    if mode in ("L", "I;16"):
        assert any("grayscale" in n for n in stack.notes)
        t = char[0].texture
        assert (t[..., 0] == t[..., 1]).all() and (t[..., 1] == t[..., 2]).all()
    if mode == "CMYK":
        assert any("CMYK" in n for n in stack.notes)


def test_cli_decompose_roundtrip_and_determinism(tmp_path, example_rgba, capsys):
    src = tmp_path / "flat.png"
    Image.fromarray(_over(example_rgba, (230, 200, 180))).save(src)
    single = tmp_path / "single"
    assert main(["decompose", str(src), "-o", str(single), "--decomposer", "single"]) == 0
    assert [l.static for l in load_layer_stack(single).layers] == [True, False]
    out = tmp_path / "stack"
    assert main(["decompose", str(src), "-o", str(out)]) == 0
    stack = load_layer_stack(out)
    assert stack.layers[0].static and not any(l.static for l in stack.layers[1:])
    first = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["decompose", str(src), "-o", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["decompose", str(src), "-o", str(out), "--force"]) == 0
    assert {p.name: p.read_bytes() for p in out.iterdir()} == first  # deterministic
    assert main(["decompose", str(tmp_path / "nope.png"), "-o", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()


def test_cli_decompose_psd(tmp_path):
    from bunraku.example.files import example_psd_path
    out = tmp_path / "psdstack"
    assert main(["decompose", str(example_psd_path()), "-o", str(out)]) == 0
    assert len(load_layer_stack(out).layers) == len(load_layer_stack(example_psd_path()).layers)
