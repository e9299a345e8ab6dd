"""``bunraku mesh`` and ``bunraku edit`` on hostile or careless input: images
over the pixel limit or with a decompression bomb in a chunk, 1x1 layers, vertex budgets
and seeds out of range; an edit that would read through a symbolic link, non-finite
numbers, meta nested deep, an over-large --replace image, files too large to carry.
Each is a one-line error (exit 2) or a correct result; real files, real CLI calls."""

from __future__ import annotations

import io
import json
import os
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bunraku.cli import main
from bunraku.edit.verify import same_tree
from bunraku.edit.write import MAX_CARRIED_BYTES
from bunraku.example import example_bundle_path
from bunraku.mesh import mesh_from_alpha
from bunraku.mesh.alpha import MAX_BUDGET
from bunraku.rig import load

SECRET = b"root:x:0:0:a file outside the bundle\n"


def one_line_error(capsys, *needles) -> str:
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("bunraku: error:"), err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err
    return err


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_claiming(w: int, h: int) -> bytes:
    """A few dozen bytes: a PNG header that claims w x h RGBA pixels, and no pixels."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"")) + _chunk(b"IEND", b"")


def jpeg_claiming(w: int, h: int) -> bytes:
    """A small JPEG whose frame header (SOF0) is patched to claim w x h pixels."""
    buf = io.BytesIO()
    Image.new("RGB", (8, 8), (200, 10, 10)).save(buf, format="JPEG")
    data = bytearray(buf.getvalue())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = struct.pack(">HH", h, w)
    return bytes(data)


def png_with_ztxt_bomb(path: Path) -> None:
    """A 16x16 PNG carrying a zTXt chunk that inflates to 64 MiB (about 65 KB on disk)."""
    buf = io.BytesIO()
    Image.new("RGBA", (16, 16), (255, 0, 0, 255)).save(buf, format="PNG")
    data = buf.getvalue()
    bomb = _chunk(b"zTXt", b"k\x00\x00" + zlib.compress(b"a" * (64 << 20), 9))
    path.write_bytes(data[:33] + bomb + data[33:])  # right after IHDR


def big_black_png(path: Path, side: int = 5000) -> None:
    """An opaque black greyscale PNG over the pixel limit (4096^2) that still decodes."""
    Image.new("L", (side, side), 0).save(path)


# ------------------------------------------------------------------ mesh


@pytest.mark.parametrize("name,data", [
    pytest.param("bomb.png", png_claiming(60000, 60000), id="png-60000"),
    pytest.param("bomb.jpg", jpeg_claiming(65000, 65000), id="jpeg-65000"),
])
def test_mesh_refuses_an_image_claiming_too_many_pixels(tmp_path, capsys, name, data):
    (tmp_path / name).write_bytes(data)
    assert main(["mesh", str(tmp_path / name)]) == 2
    one_line_error(capsys, name, "pixels")


def test_mesh_refuses_a_decodable_image_over_the_pixel_limit(tmp_path, capsys):
    big_black_png(tmp_path / "black.png")
    assert main(["mesh", str(tmp_path / "black.png")]) == 2
    one_line_error(capsys, "black.png", "5000x5000", "limit")


def test_mesh_refuses_a_png_with_a_text_chunk_bomb(tmp_path, capsys):
    png_with_ztxt_bomb(tmp_path / "ztxt.png")
    assert main(["mesh", str(tmp_path / "ztxt.png")]) == 2
    one_line_error(capsys, "ztxt.png", "not a readable image")


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (2, 1), (1, 7), (2, 2)])
def test_a_tiny_layer_meshes_to_a_valid_mesh_covering_it(shape):
    alpha = np.full(shape, 255, np.uint8)
    m = mesh_from_alpha(alpha)
    h, w = shape
    assert m.vertex_count >= 3 and m.face_count >= 1
    assert (m.vertices_px >= 0).all() and (m.vertices_px <= (w, h)).all()
    assert (m.uvs >= 0).all() and (m.uvs <= 1).all()
    a, b, c = (m.vertices_px[m.triangles[:, k]] for k in range(3))
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    assert (area2 > 0).all()  # counter-clockwise on screen, none degenerate
    assert np.isclose(area2.sum() / 2, w * h)  # the footprint is the whole texture


@pytest.mark.parametrize("shape", [(1, 1), (2, 2)])
def test_mesh_cli_on_a_tiny_layer_meshes_or_says_one_line(tmp_path, capsys, shape):
    f = tmp_path / "tiny.png"
    Image.new("RGBA", shape[::-1], (255, 0, 0, 255)).save(f)
    rc = main(["mesh", str(f), "--json"])
    if rc == 2:
        one_line_error(capsys, "tiny.png")
        return
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["stats"]["coverage"] == 1.0 and len(d["triangles"]) >= 1


@pytest.mark.parametrize("argv,needle", [
    (["--budget", str(MAX_BUDGET + 1)], f"--budget {MAX_BUDGET + 1}"),
    (["--budget", "0"], "--budget 0"),
    (["--budget", "-5"], "--budget -5"),
    (["--seed", "-1"], "--seed -1"),
])
def test_mesh_refuses_budgets_and_seeds_out_of_range(tmp_path, capsys, argv, needle):
    Image.new("RGBA", (8, 8), (255, 0, 0, 255)).save(tmp_path / "l.png")
    assert main(["mesh", str(tmp_path / "l.png"), *argv]) == 2
    one_line_error(capsys, needle)


def test_mesh_accepts_the_largest_budget(tmp_path, capsys):
    Image.new("RGBA", (16, 16), (255, 0, 0, 255)).save(tmp_path / "l.png")
    assert main(["mesh", str(tmp_path / "l.png"), "--budget", str(MAX_BUDGET), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["vertices_px"]) <= MAX_BUDGET


# ------------------------------------------------------------------ edit


@pytest.fixture
def bundle(tmp_path) -> Path:
    b = tmp_path / "src.bunraku"
    shutil.copytree(example_bundle_path(), b)
    (tmp_path / "secret.txt").write_bytes(SECRET)
    return b


def edit(src: Path, out: Path, *extra: str) -> int:
    return main(["edit", str(src), "-o", str(out), "--layer", "hair", *extra])


def all_bytes(root: Path) -> bytes:
    return b"".join(p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file() and not p.is_symlink())


def test_edit_does_not_carry_files_through_symbolic_links(bundle, tmp_path, capsys):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "passwd").write_bytes(SECRET)
    (bundle / "textures" / "README").symlink_to(tmp_path / "secret.txt")
    (bundle / "linked").symlink_to(outside, target_is_directory=True)
    (bundle / "NOTES.txt").write_bytes(b"artist notes")  # not named by rig.json: left behind too
    out = tmp_path / "out.bunraku"
    assert edit(bundle, out, "--hue", "30") == 0
    assert "verified" in capsys.readouterr().out
    assert SECRET not in all_bytes(out)
    assert not (out / "textures" / "README").exists() and not (out / "linked").exists()
    assert not (out / "NOTES.txt").exists()
    load(out)


def test_edit_refuses_a_named_texture_behind_a_symbolic_link(bundle, tmp_path, capsys):
    doc = json.loads((bundle / "rig.json").read_text())
    tex = bundle / doc["layers"][0]["texture"]  # a layer the edit does not touch
    real = tex.with_name("real-" + tex.name)
    tex.rename(real)
    tex.symlink_to(real.name)  # inside the bundle, so the bundle itself loads
    load(bundle)
    out = tmp_path / "out.bunraku"
    assert edit(bundle, out, "--hue", "30") == 2
    one_line_error(capsys, "layers[0].texture", "symbolic link")
    assert not out.exists()


def test_edit_skips_a_fifo_instead_of_reading_it(bundle, tmp_path, capsys):
    os.mkfifo(bundle / "pipe")  # opening it for reading would block forever
    out = tmp_path / "out.bunraku"
    assert edit(bundle, out, "--hue", "30") == 0
    assert not (out / "pipe").exists()


@pytest.mark.parametrize("argv,needle", [
    (["--hue", "nan"], "--hue nan"),
    (["--value", "inf"], "--value inf"),
    (["--saturation", "nan"], "--saturation nan"),
    (["--hue=-inf"], "--hue -inf"),
    (["--map-color", "#000000", "#ff0000", "--tolerance", "nan"], "--tolerance nan"),
    (["--hue", "30", "--protect-skin", "--skin-tolerance", "nan"], "--skin-tolerance nan"),
])
def test_edit_refuses_non_finite_numbers(bundle, tmp_path, capsys, argv, needle):
    out = tmp_path / "out.bunraku"
    assert edit(bundle, out, *argv) == 2
    one_line_error(capsys, needle, "finite")
    assert not out.exists()


def test_edit_checks_the_preview_size_before_writing(bundle, tmp_path, capsys):
    out = tmp_path / "out.bunraku"
    assert edit(bundle, out, "--hue", "30", "--preview", str(tmp_path / "s.png"), "--preview-size", "0") == 2
    one_line_error(capsys, "--preview-size 0")
    assert not out.exists()


def test_edit_on_a_bundle_with_deeply_nested_meta(bundle, tmp_path, capsys):
    doc = json.loads((bundle / "rig.json").read_text())
    meta: dict = {}
    node = meta
    for _ in range(500):
        node["a"] = {}
        node = node["a"]
    doc["meta"] = meta
    (bundle / "rig.json").write_text(json.dumps(doc))
    out = tmp_path / "out.bunraku"
    # the bundle reader refuses meta nested past its limit before the edit compares anything
    assert edit(bundle, out, "--hue", "30") == 2
    one_line_error(capsys, "nested")
    assert not out.exists()


def test_same_tree_is_iterative_and_keeps_the_comparison_rules():
    deep_a, deep_b = [], []
    for _ in range(100_000):
        deep_a, deep_b = [deep_a], [deep_b]
    assert same_tree(deep_a, deep_b)
    assert not same_tree(deep_a, [deep_b])
    assert same_tree({"x": 1, "texture": "a"}, {"x": 1.0, "texture": "b"}, skip=frozenset({"texture"}))
    strict = lambda x, y: json.dumps(x) == json.dumps(y)  # noqa: E731 (meta: 1 and 1.0 differ)
    assert not same_tree({"x": 1}, {"x": 1.0}, strict)
    assert not same_tree({"x": [1, 2]}, {"x": [1]}) and not same_tree({"x": {}}, {"x": []})


def test_edit_replace_refuses_an_image_over_the_pixel_limit(bundle, tmp_path, capsys):
    big_black_png(tmp_path / "big.png")
    out = tmp_path / "out.bunraku"
    assert edit(bundle, out, "--replace", str(tmp_path / "big.png"), "--fit") == 2
    one_line_error(capsys, "big.png", "limit")
    assert not out.exists()


def test_edit_never_reads_a_file_rig_json_does_not_name(bundle, tmp_path, capsys):
    with open(bundle / "huge.bin", "wb") as f:
        f.truncate(MAX_CARRIED_BYTES + 1)  # sparse: nothing on disk
    out = tmp_path / "out.bunraku"
    assert edit(bundle, out, "--hue", "30") == 0
    assert not (out / "huge.bin").exists()
