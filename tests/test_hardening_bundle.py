"""Hostile bundles and arguments for the bundle reader and the pose/render runtime:
each case is a real bundle on disk (the example, mutated) through the real
CLI, and must end in exit 2 with one line on stderr, never a traceback or a wrong success.
"""

import inspect
import json
import math
import os
import resource
import shutil
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bunraku.cli import main
from bunraku.errors import UserError
from bunraku.example import build_example_rig, example_bundle_path
from bunraku.images import check_size
from bunraku.rig import load, pose, save
from bunraku.rig.bundle import schema

PY = sys.executable
REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ helpers


@pytest.fixture
def bundle(tmp_path) -> Path:
    b = tmp_path / "b.bunraku"
    shutil.copytree(example_bundle_path(), b)
    return b


def doc_of(b: Path) -> dict:
    return json.loads((b / "rig.json").read_text())


def write_doc(b: Path, doc: dict) -> None:
    (b / "rig.json").write_text(json.dumps(doc))


def edit(b: Path, fn) -> Path:
    doc = doc_of(b)
    fn(doc)
    write_doc(b, doc)
    return b


def patch_bin(b: Path, byte_offset: int, arr: np.ndarray) -> None:
    data = bytearray((b / "rig.bin").read_bytes())
    raw = arr.tobytes()
    data[byte_offset : byte_offset + len(raw)] = raw
    (b / "rig.bin").write_bytes(bytes(data))


def fails(capsys, argv, needle: str) -> str:
    """Run the CLI in-process; it must exit 2 with exactly one stderr line holding needle."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("bunraku: error: ") and needle in lines[0], lines[0]
    return lines[0]


def info_json(capsys, b: Path) -> dict:
    assert main(["info", str(b), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


# ------------------------------------------------------------------ JSON depth


def test_deeply_nested_rig_json_is_refused(bundle, capsys):
    (bundle / "rig.json").write_text('{"asset": ' + "[" * 100_000 + "]" * 100_000 + "}")
    fails(capsys, ["info", bundle], "nested too deeply")


def test_meta_5000_deep_is_refused(bundle, capsys):
    text = (bundle / "rig.json").read_text().rstrip()
    deep = '{"a": ' * 5000 + "1" + "}" * 5000
    (bundle / "rig.json").write_text(text[:-1] + ', "meta": ' + deep + "}")
    fails(capsys, ["info", bundle], "nested too deeply")


def test_meta_depth_is_capped(bundle, capsys):
    deep: dict = {}
    for _ in range(100):  # json parses this fine; the reader caps it
        deep = {"a": deep}
    edit(bundle, lambda d: d.update(meta=deep))
    fails(capsys, ["info", bundle], "meta: nested more than 64 levels deep")


def test_scalar_top_level_fields_are_schema_errors(bundle, capsys):
    edit(bundle, lambda d: d.update(tracks=5))
    fails(capsys, ["info", bundle], "tracks: 5 is not of type 'array'")


@pytest.mark.parametrize("where", ["name", "meta", "key"])
def test_lone_surrogates_are_refused(bundle, capsys, where):
    text = (bundle / "rig.json").read_text()
    if where == "name":
        text = text.replace('"name": "Back hair"', '"name": "Back \\ud800 hair"', 1)
    elif where == "meta":
        text = text.replace('"meta": {', '"meta": {"\\udfff": 1, ', 1)
    else:
        text = text.replace('"asset": {', '"\\ud800": 1, "asset": {', 1)
    assert "ud" in text
    (bundle / "rig.json").write_text(text)
    for cmd in ("info", "pose"):
        fails(capsys, [cmd, bundle, "--json"], "lone surrogate escape")


# ------------------------------------------------------------------ integers as floats


def test_integral_floats_are_integers(bundle, capsys):
    want = info_json(capsys, bundle)

    def floats(d):
        d["canvas"]["width"] = 480.0
        m = d["layers"][0]["mesh"]
        m["vertex_count"] = float(m["vertex_count"])
        m["vertices"]["byte_offset"] = 0.0
        m["vertices"]["shape"] = [float(s) for s in m["vertices"]["shape"]]
        d["layers"][0]["box"] = [float(v) for v in d["layers"][0]["box"]]

    edit(bundle, floats)
    assert info_json(capsys, bundle) == want
    rig = load(bundle)
    assert type(rig.canvas.width) is int and type(rig.layers[0].mesh.vertex_count) is int
    png = bundle.parent / "r.png"
    assert main(["render", str(bundle), "-o", str(png), "--size", "32"]) == 0
    assert Image.open(png).size == (24, 32)


def test_non_integral_count_is_refused(bundle, capsys):
    edit(bundle, lambda d: d["layers"][0]["mesh"].update(vertex_count=79.5))
    fails(capsys, ["info", bundle], "layers[0].mesh.vertex_count: 79.5 is not of type 'integer'")


# ------------------------------------------------------------------ counts and extents


@pytest.mark.parametrize("count", [2**62, 2**63, 10**30])
def test_huge_counts_are_refused(bundle, capsys, count):
    def huge(d):
        m = d["layers"][0]["mesh"]
        m["vertex_count"] = count
        m["vertices"]["shape"] = [count, 2]
        m["uvs"]["shape"] = [count, 2]

    edit(bundle, huge)
    fails(capsys, ["info", bundle], "vertices and 2,218 triangles in all, above the limit")


def test_huge_byte_offset_is_refused(bundle, capsys):
    # the extent arithmetic is in Python ints: 2**63 + n does not wrap around
    edit(bundle, lambda d: d["layers"][0]["mesh"]["vertices"].update(byte_offset=2**63))
    fails(capsys, ["info", bundle], "layers[0].mesh.vertices: reaches byte")


def test_aliased_accessors_are_refused(bundle, capsys):
    def alias(d):
        m = d["layers"][0]["mesh"]
        m["uvs"]["byte_offset"] = m["vertices"]["byte_offset"]

    edit(bundle, alias)
    fails(capsys, ["info", bundle], "layers[0].mesh.uvs: overlaps layers[0].mesh.vertices")


def _limited(args, cwd):
    """The CLI in a child limited to 3 GiB of address space (a MemoryError shows as a traceback)."""
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    env = {**os.environ, "PYTHONPATH": str(REPO), "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run([PY, "-m", "bunraku", *args], capture_output=True, text=True, cwd=cwd,
                          preexec_fn=limit, env=env, timeout=60)


def test_sparse_huge_buffer_is_refused_without_reading_it(bundle):
    size = 8 << 30
    with open(bundle / "rig.bin", "r+b") as f:
        f.truncate(size)  # sparse: costs no disk
    edit(bundle, lambda d: d["buffer"].update(byte_length=size))
    r = _limited(["info", str(bundle)], bundle.parent)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "rig.bin: the buffer is 8,589,934,592 bytes, above the limit" in r.stderr


def test_vertex_total_is_capped_before_reading(bundle, capsys):
    # 11 million vertices fit a sparse 256 MiB buffer, but pose would print them all
    n = 11_000_000

    def many(d):
        m = d["layers"][0]["mesh"]
        m["vertex_count"] = n
        m["vertices"]["shape"] = m["uvs"]["shape"] = [n, 2]

    edit(bundle, many)
    fails(capsys, ["pose", bundle], "layers: 11,001,432 vertices and 2,218 triangles in all, above the limit")


def test_rig_without_triangles_renders_transparent(bundle, tmp_path, capsys):
    def no_triangles(d):
        for l in d["layers"]:
            l["mesh"]["triangle_count"] = 0
            l["mesh"]["triangles"]["shape"] = [0, 3]

    edit(bundle, no_triangles)
    png = tmp_path / "x.png"
    assert main(["render", str(bundle), "-o", str(png), "--size", "32"]) == 0
    with Image.open(png) as im:
        assert im.size == (24, 32) and not np.asarray(im)[..., 3].any()


def test_buffer_accessors_must_fit_declared_length(bundle, capsys):
    # one accessor ending past the real file: refused before any read
    def past(d):
        d["layers"][-1]["mesh"]["uvs"]["byte_offset"] = d["buffer"]["byte_length"]

    edit(bundle, past)
    fails(capsys, ["info", bundle], "reaches byte")


# ------------------------------------------------------------------ paths and symlinks


def test_nul_byte_in_texture_uri(bundle, capsys):
    edit(bundle, lambda d: d["layers"][0].update(texture="textures/\u0000.png"))
    fails(capsys, ["info", bundle], "layers[0].texture: path contains a NUL byte")


def test_nul_byte_in_buffer_uri(bundle, capsys):
    edit(bundle, lambda d: d["buffer"].update(uri="rig\u0000.bin"))
    fails(capsys, ["info", bundle], "buffer.uri: path contains a NUL byte")


def test_overlong_texture_name(bundle, capsys):
    edit(bundle, lambda d: d["layers"][0].update(texture="textures/" + "a" * 5000 + ".png"))
    fails(capsys, ["info", bundle], "layers[0].texture: path is too long")


def test_texture_symlinked_to_itself(bundle, capsys):
    t = bundle / "textures" / "0000.png"
    t.unlink()
    t.symlink_to("0000.png")
    fails(capsys, ["info", bundle], "layers[0].texture: path 'textures/0000.png' cannot be resolved")


def test_texture_symlinked_outside_is_refused(bundle, tmp_path, capsys):
    # a perfectly valid PNG of the right size, but outside the bundle: never read
    t = bundle / "textures" / "0000.png"
    outside = tmp_path / "outside.png"
    shutil.copy(t, outside)
    t.unlink()
    t.symlink_to(outside)
    fails(capsys, ["info", bundle], "layers[0].texture: path 'textures/0000.png' leaves the bundle")
    for cmd in (["pose", bundle], ["render", bundle, "-o", tmp_path / "x.png"],
                ["loop", bundle, "--param", "ParamAngleX", "-o", tmp_path / "x.gif"]):
        fails(capsys, cmd, "leaves the bundle")
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "x.gif").exists()


def test_textures_folder_symlinked_outside(bundle, tmp_path, capsys):
    shutil.move(bundle / "textures", tmp_path / "elsewhere")
    (bundle / "textures").symlink_to(tmp_path / "elsewhere")
    fails(capsys, ["info", bundle], "leaves the bundle")


def test_buffer_symlinked_outside(bundle, tmp_path, capsys):
    shutil.move(bundle / "rig.bin", tmp_path / "rig.bin")
    (bundle / "rig.bin").symlink_to(tmp_path / "rig.bin")
    fails(capsys, ["info", bundle], "buffer.uri: path 'rig.bin' leaves the bundle")


def test_texture_is_a_folder(bundle, capsys):
    t = bundle / "textures" / "0000.png"
    t.unlink()
    t.mkdir()
    fails(capsys, ["info", bundle], "layers[0].texture: not a regular file")


def test_texture_not_a_png(bundle, capsys):
    Image.new("RGBA", (253, 378)).save(bundle / "textures" / "0000.png", format="BMP")
    fails(capsys, ["info", bundle], "layers[0].texture: not a PNG file")


@pytest.mark.skipif("min_side" not in inspect.signature(check_size).parameters,
                    reason="needs images.check_size(min_side), on main since 543542e")
def test_one_pixel_wide_texture_still_loads(tmp_path):
    rig = build_example_rig()
    rig.layers[0].texture = np.full((5, 1, 4), 200, np.uint8)
    rig.layers[0].box = (10, 10, 1, 5)
    back = load(save(rig, tmp_path / "x.bunraku"))
    assert np.array_equal(back.layers[0].texture, rig.layers[0].texture)


def test_texture_bomb_beyond_its_box_is_never_decoded(bundle, capsys):
    # a PNG whose header claims 8000x8000 (under Pillow's own bomb limit): refused from
    # its header, since the box says otherwise, before any pixel is decoded
    t = bundle / "textures" / "0000.png"
    data = bytearray(t.read_bytes())
    ihdr = struct.pack(">II", 8000, 8000) + bytes(data[24:29])
    data[16:33] = ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    t.write_bytes(bytes(data))
    fails(capsys, ["info", bundle], "layers[0].box: texture is 8000x8000 but the box says 253x378")


def test_box_over_the_pixel_limit_is_refused(bundle, capsys):
    edit(bundle, lambda d: d["layers"][0].update(box=[0, 0, 5000, 5000]))
    fails(capsys, ["info", bundle], "layers[0].box: 5000x5000")


def test_box_far_off_canvas_is_refused(bundle, capsys):
    edit(bundle, lambda d: d["layers"][0].update(box=[2**40, -(2**40), 253, 378]))
    fails(capsys, ["info", bundle], "layers[0].box: position")


# ------------------------------------------------------------------ dtypes and alignment


@pytest.mark.parametrize(
    "accessor,dtype,want", [("vertices", "uint32", "float32"), ("uvs", "uint32", "float32"),
                            ("triangles", "float32", "uint32")]
)
def test_swapped_dtypes_are_refused(bundle, capsys, accessor, dtype, want):
    edit(bundle, lambda d: d["layers"][0]["mesh"][accessor].update(dtype=dtype))
    fails(capsys, ["info", bundle], f"layers[0].mesh.{accessor}.dtype: {want!r} was expected")


def test_swapped_offsets_dtype_is_refused(bundle, capsys):
    edit(bundle, lambda d: d["tracks"][0]["offsets"].update(dtype="uint32"))
    fails(capsys, ["pose", bundle], "tracks[0].offsets.dtype: 'float32' was expected")


def test_misaligned_byte_offset_is_refused(bundle, capsys):
    edit(bundle, lambda d: d["layers"][0]["mesh"]["vertices"].update(byte_offset=4))
    fails(capsys, ["info", bundle], "layers[0].mesh.vertices.byte_offset: 4 is not a multiple of 8")


# ------------------------------------------------------------------ canvas size


@pytest.mark.parametrize("width", [10**5, 2**31, 10**30])
@pytest.mark.parametrize("cmd", ["info", "pose"])
def test_canvas_too_large(bundle, capsys, width, cmd):
    edit(bundle, lambda d: d["canvas"].update(width=width))
    fails(capsys, [cmd, bundle], "canvas.width: ")


def test_schema_and_validator_share_the_canvas_limit():
    from bunraku.rig.model import MAX_CANVAS_SIDE

    canvas = schema()["properties"]["canvas"]["properties"]
    assert canvas["width"]["maximum"] == canvas["height"]["maximum"] == MAX_CANVAS_SIDE


def test_canvas_area_is_capped(bundle, capsys):
    # each side within the limit, the area not
    edit(bundle, lambda d: d["canvas"].update(width=30000, height=30000))
    fails(capsys, ["info", bundle], "canvas: size 30000x30000 is above the limit")


def test_render_of_a_big_canvas_needs_size(bundle, tmp_path, capsys):
    edit(bundle, lambda d: d["canvas"].update(width=12000, height=16000))
    fails(capsys, ["render", bundle, "-o", tmp_path / "x.png"], "pass --size")
    assert not (tmp_path / "x.png").exists()


# ------------------------------------------------------------------ non-finite numbers


def test_inf_vertex_names_the_layer(bundle, capsys):
    acc = doc_of(bundle)["layers"][2]["mesh"]["uvs"]
    patch_bin(bundle, acc["byte_offset"] + 4, np.array([np.inf], "<f4"))
    fails(capsys, ["info", bundle], "layers[2].mesh.uvs: non-finite number")


def test_nan_offset_names_the_track(bundle, capsys):
    acc = doc_of(bundle)["tracks"][5]["offsets"]
    patch_bin(bundle, acc["byte_offset"], np.array([np.nan], "<f4"))
    fails(capsys, ["pose", bundle], "tracks[5].offsets: non-finite number")


def test_huge_vertex_is_refused(bundle, capsys):
    acc = doc_of(bundle)["layers"][1]["mesh"]["vertices"]
    patch_bin(bundle, acc["byte_offset"], np.array([3e38], "<f4"))
    fails(capsys, ["info", bundle], "layers[1] ('")


def _with_number(b: Path, put, text: str) -> None:
    """Write rig.json with the number ``text`` verbatim where ``put`` puts a marker."""
    doc = doc_of(b)
    put(doc, 0.123456789)
    (b / "rig.json").write_text(json.dumps(doc).replace("0.123456789", text, 1))


@pytest.mark.parametrize("field", ["keys", "draw_order"])
def test_keys_beyond_float32_are_refused(bundle, capsys, field):
    _with_number(bundle, lambda d, m: d["tracks"][0].update({field: [m] * len(d["tracks"][0]["keys"])}), "-1e39")
    line = fails(capsys, ["info", bundle], f"tracks[0].{field}[0]: ")
    assert line.endswith("is not a finite float32 number")


@pytest.mark.parametrize("where", ["keys", "meta", "parameter"])
def test_numbers_overflowing_to_inf_are_refused(bundle, capsys, where):
    put = {
        "keys": lambda d, m: d["tracks"][0]["keys"].__setitem__(0, m),
        "meta": lambda d, m: d.update(meta={"x": m}),
        "parameter": lambda d, m: d["parameters"][0].update(max=m),
    }[where]
    _with_number(bundle, put, "1e309")
    fails(capsys, ["info", bundle, "--json"], "invalid JSON (number 1e309 is out of range)")


def test_long_ids_keep_messages_short(bundle, capsys):
    def long_id(d):
        for t in d["tracks"]:
            t["layer"] = "x" * 100_000 if t["layer"] == "hair_back" else t["layer"]
        d["layers"][0].update(id="x" * 100_000, **{"class": "hair/everything"})

    edit(bundle, long_id)
    line = fails(capsys, ["info", bundle], "'hair/everything' is not a taxonomy subclass")
    assert len(line) < 600


def test_huge_integer_messages_stay_short(bundle, capsys):
    _with_number(bundle, lambda d, m: d["layers"][0]["mesh"]["vertices"].update(byte_offset=m), "8" * 4000)
    line = fails(capsys, ["info", bundle], "layers[0].mesh.vertices: reaches byte")
    assert len(line) < 600


def test_parameter_range_beyond_float32_is_refused(bundle, capsys):
    edit(bundle, lambda d: d["parameters"][0].update(min=-1e308, max=1e308))
    fails(capsys, ["info", bundle], "parameters[0].min: -1e+308 is not a finite float32 number")


@pytest.mark.parametrize("where", ["keys", "parameter"])
def test_integers_too_large_for_a_float_are_refused(bundle, capsys, where):
    put = {
        "keys": lambda d, m: d["tracks"][0]["keys"].__setitem__(0, m),
        "parameter": lambda d, m: d["parameters"][0].update(max=m),
    }[where]
    _with_number(bundle, put, "9" * 400)
    fails(capsys, ["info", bundle], "is not a finite float32 number")


# ------------------------------------------------------------------ parameter values


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e309", "-1e309", "NaN"])
def test_pose_set_non_finite(capsys, value):
    fails(capsys, ["pose", example_bundle_path(), "--set", f"ParamAngleX={value}"], "is not a finite number")


def test_render_set_nan(tmp_path, capsys):
    fails(capsys, ["render", example_bundle_path(), "-o", tmp_path / "x.png", "--set", "ParamAngleX=nan"],
          "is not a finite number")
    assert not (tmp_path / "x.png").exists()


def test_pose_library_refuses_non_finite():
    rig = load(example_bundle_path())
    for v in (math.nan, math.inf, -math.inf):
        with pytest.raises(UserError, match="ParamAngleX.*not a finite number"):
            pose(rig, {"ParamAngleX": v})


def test_pose_json_stays_valid_for_big_values(capsys):
    assert main(["pose", str(example_bundle_path()), "--set", "ParamAngleX=1e300"]) == 0
    out = capsys.readouterr().out
    json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in JSON output"))


# ------------------------------------------------------------------ render / loop arguments


@pytest.mark.parametrize("fps", ["0", "-1", "nan", "inf"])
def test_loop_bad_fps(tmp_path, capsys, fps):
    out = tmp_path / "x.gif"
    fails(capsys, ["loop", example_bundle_path(), "--param", "ParamAngleX", "-o", out, "--frames", "2",
                   "--size", "16", "--fps", fps], "--fps")
    assert not out.exists()


def test_write_animation_refuses_bad_fps(tmp_path):
    from bunraku.render.video import write_animation

    frames = [np.zeros((4, 4, 4), np.uint8)] * 2
    for fps in (0.0, -3.0, math.nan, math.inf):
        with pytest.raises(UserError, match="fps"):
            write_animation(frames, tmp_path / "x.gif", fps=fps)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("args,needle", [
    (["--frames", "0"], "--frames 0"),
    (["--frames", "-3"], "--frames -3"),
    (["--size", "0"], "--size 0"),
    (["--size", "-5"], "--size -5"),
])
def test_loop_bad_counts(tmp_path, capsys, args, needle):
    fails(capsys, ["loop", example_bundle_path(), "--param", "ParamAngleX", "-o", tmp_path / "x.gif", *args],
          needle)


@pytest.mark.parametrize("size", ["0", "-5", "100000"])
def test_render_bad_size(tmp_path, capsys, size):
    fails(capsys, ["render", example_bundle_path(), "-o", tmp_path / "x.png", "--size", size], f"--size {size}")


def test_loop_frames_beyond_memory_are_refused(tmp_path):
    out = tmp_path / "x.gif"
    r = _limited(["loop", str(example_bundle_path()), "--param", "ParamAngleX", "-o", str(out),
                  "--frames", "100000"], tmp_path)
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "need 2 to 10,000" in r.stderr
    assert not out.exists()
    # within the frame cap, the byte limit still refuses frames that would not fit in memory
    r = _limited(["loop", str(example_bundle_path()), "--param", "ParamAngleX", "-o", str(out),
                  "--frames", "10000", "--size", "8192"], tmp_path)
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "above the limit of 4 GiB" in r.stderr
    assert not out.exists()
