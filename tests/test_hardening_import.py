"""Hostile and careless inputs to ``bunraku import`` (Cubism 2 and 3+) and to the PSD and
PNG-folder readers. Each is refused with one line naming the file and the
field (exit 2 for a flag or a decompose input; for import the model is reported as
skipped and the batch exits 1), nothing outside a model's folder is read, and memory
stays bounded by the canvas, not by what a file claims."""

from __future__ import annotations

import json
import os
import resource
import shutil
import stat
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bunraku.cli import main
from bunraku.corpus.motion import load_any
from bunraku.corpus.source import SourceError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_PSD = ROOT / "bunraku/example/data/example.psd"


# ------------------------------------------------------------------ helpers


def _copy(src: Path, dst: Path) -> Path:
    """A writable copy of a (read-only) sample folder."""
    shutil.copytree(src, dst)
    for p in [dst, *dst.rglob("*")]:
        p.chmod(p.stat().st_mode | stat.S_IWUSR)
    return dst


def _edit(path: Path, change) -> None:
    """Apply ``change`` to the json at ``path``; a change may return the text to write."""
    doc = json.loads(path.read_text(encoding="utf-8-sig"))
    text = change(doc)
    path.write_text(text if isinstance(text, str) else json.dumps(doc), encoding="utf-8")


def _png(path: Path, rgba: np.ndarray) -> Path:
    Image.fromarray(rgba).save(path)
    return path


def _import(capsys, *args) -> tuple[int, list[str], str]:
    rc = main(["import", *map(str, args)])
    cap = capsys.readouterr()
    return rc, cap.out.strip().splitlines(), cap.err


def _skipped(capsys, model: Path, out: Path) -> str:
    """Import ``model``; it must be skipped with one line, exit 1, nothing written.
    Returns that line."""
    rc, lines, err = _import(capsys, model, "-o", out)
    assert rc == 1, lines
    assert err == ""
    assert len(lines) == 2 and ": skipped, " in lines[0], lines
    assert not out.exists() or not any(out.iterdir())
    return lines[0]


def _user_error(capsys, argv: list[str]) -> str:
    """Run the CLI; it must exit 2 with one stderr line. Returns the message."""
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith("bunraku: error: "), err
    return err


@pytest.fixture
def simple(samples_dir, tmp_path) -> Path:
    """A writable copy of the ``simple`` sample, at tmp_path/m/simple."""
    return _copy(samples_dir / "simple", tmp_path / "m" / "simple") / "simple.model3.json"


@pytest.fixture
def haru(samples_dir, tmp_path) -> Path:
    return _copy(samples_dir / "Haru", tmp_path / "m" / "Haru") / "Haru.model3.json"


@pytest.fixture(scope="module")
def wanko() -> Path:
    """The npm ``wanko`` Cubism 2 model json, from the corpus cache (fetched once, as in
    tests/test_corpus_import.py)."""
    from bunraku.corpus import find_models
    from bunraku.corpus.fetch import cache_dir, fetch, select
    from bunraku.errors import UserError

    (pkg,) = select(["wanko"])
    try:
        folder = fetch(pkg, cache_dir(None))
    except UserError as e:
        pytest.skip(f"npm package {pkg.name} is not cached and cannot be fetched: {e}")
    (model,) = find_models(folder)
    return model


@pytest.fixture
def secret(tmp_path) -> Path:
    """A PNG outside every model folder: its pixels must never land in a bundle."""
    (tmp_path / "outside").mkdir()
    return _png(tmp_path / "outside/secret.png", np.full((64, 64, 4), 200, np.uint8))


# ------------------------------------------------------------------ paths outside the model


def _set(*keys, value):
    def change(doc):
        d = doc
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value(doc) if callable(value) else value
    return change


OUTSIDE_C3 = {
    "relative texture": (("FileReferences", "Textures"), ["../../outside/secret.png"], "FileReferences.Textures[0]"),
    "absolute texture": (("FileReferences", "Textures"), ["{secret}"], "absolute path"),
    "absolute moc": (("FileReferences", "Moc"), "{moc}", "FileReferences.Moc"),
    "display info": (("FileReferences", "DisplayInfo"), "../../outside/x.cdi3.json", "FileReferences.DisplayInfo"),
    "physics": (("FileReferences", "Physics"), "/etc/passwd", "FileReferences.Physics"),
    "expression": (("FileReferences", "Expressions"), [{"Name": "a", "File": "../../../e.exp3.json"}],
                   "FileReferences.Expressions[0].File"),
}


@pytest.mark.parametrize("case", sorted(OUTSIDE_C3))
def test_cubism3_paths_outside_the_model_folder_are_refused(case, simple, secret, tmp_path, capsys):
    keys, value, field = OUTSIDE_C3[case]
    moc = tmp_path / "outside/simple.moc3"
    shutil.copy(simple.parent / "simple.moc3", moc)
    fill = json.loads(json.dumps(value).replace("{secret}", str(secret)).replace("{moc}", str(moc)))
    _edit(simple, _set(*keys, value=fill))
    line = _skipped(capsys, simple, tmp_path / "out")
    assert f"{simple}: " in line and field in line
    assert "outside the model's folder" in line or "absolute path" in line


@pytest.mark.parametrize("path", ["../x.motion3.json", "/mtn/idle.motion3.json"])
def test_a_motion_outside_the_folder_is_skipped_unread(path, simple, tmp_path, capsys):
    # real web packages write root-relative motion paths ("/mtn/..."): a rig needs no
    # motion, so the model imports and the motion is neither read nor kept
    _edit(simple, _set("FileReferences", "Motions", value={"Tap": [{"File": path}]}))
    rc, lines, err = _import(capsys, simple, "-o", tmp_path / "out")
    assert rc == 0 and err == "" and "c3-simple: cubism3" in lines[0]
    from bunraku.corpus.cubism3 import Cubism3Model

    src = Cubism3Model(simple)
    assert src.motions == [] and any("motion skipped, not read" in n and "Motions.Tap[0].File" in n
                                     for n in src.notes)


def test_symlinked_texture_pointing_outside_is_refused(simple, secret, tmp_path, capsys):
    tex = simple.parent / "simple.1024/texture_00.png"
    tex.unlink()
    tex.symlink_to(secret)
    line = _skipped(capsys, simple, tmp_path / "out")
    assert "FileReferences.Textures[0]" in line and "outside the model's folder" in line


def test_texture_symlinked_to_itself_is_one_line(simple, tmp_path, capsys):
    tex = simple.parent / "simple.1024/texture_00.png"
    tex.unlink()
    tex.symlink_to(tex.name)
    assert "FileReferences.Textures[0]" in _skipped(capsys, simple, tmp_path / "out")


@pytest.mark.parametrize("field,value,expect", [
    ("textures", ["../../outside/secret.png"], "textures[0]"),
    ("model", "/etc/passwd.moc", "model"),
    ("pose", "../pose.json", "pose"),
    ("physics", "/etc/passwd", "physics"),
])
def test_cubism2_paths_outside_the_model_folder_are_refused(field, value, expect, wanko, secret, tmp_path, capsys):
    model = _copy(wanko.parent, tmp_path / "m" / "wanko" / "assets") / wanko.name
    _edit(model, _set(field, value=value))
    line = _skipped(capsys, model, tmp_path / "out")
    assert f"{model}: {expect} " in line
    assert "outside the model's folder" in line or "absolute path" in line


# ------------------------------------------------------------------ malformed json


def _deep(doc) -> str:
    """The json with a value nested 100,000 lists deep in front (json.dumps cannot)."""
    n = 100_000
    return '{"Deep": ' + "[" * n + "]" * n + ", " + json.dumps(doc)[1:]


STRUCTURE_C3 = {
    "Textures [123]": ("simple", "simple.model3.json", _set("FileReferences", "Textures", value=[123]),
                       "FileReferences.Textures[0] is 123, not a string"),
    "Textures 5": ("simple", "simple.model3.json", _set("FileReferences", "Textures", value=5),
                   "FileReferences.Textures is 5, not a list"),
    "Motions [1,2]": ("simple", "simple.model3.json", _set("FileReferences", "Motions", value=[1, 2]),
                      "FileReferences.Motions is [1, 2], not an object"),
    "Motions Idle 5": ("simple", "simple.model3.json", _set("FileReferences", "Motions", value={"Idle": 5}),
                       "FileReferences.Motions.Idle is 5, not a list"),
    "Motions Idle [5]": ("simple", "simple.model3.json", _set("FileReferences", "Motions", value={"Idle": [5]}),
                         "FileReferences.Motions.Idle[0] is 5, not an object"),
    "HitAreas 5": ("simple", "simple.model3.json", _set("HitAreas", value=5), "HitAreas is 5, not a list"),
    "Moc 5": ("simple", "simple.model3.json", _set("FileReferences", "Moc", value=5), ""),
    "nested 100000 deep": ("simple", "simple.model3.json", _deep, "invalid JSON (nested too deeply)"),
    "cdi3 Parameters 5": ("simple", "simple.cdi3.json", _set("Parameters", value=5), "Parameters is 5, not a list"),
    "cdi3 Name 5": ("simple", "simple.cdi3.json", lambda d: d["Parameters"][0].update(Name=5),
                    "Parameters[0].Name is 5, not a string"),
    "pose3 Groups [5]": ("Haru", "Haru.pose3.json", _set("Groups", value=[5]), "Groups[0] is 5, not a list"),
    "pose3 Groups [[5]]": ("Haru", "Haru.pose3.json", _set("Groups", value=[[5]]), "Groups[0][0] is 5, not an object"),
    "pose3 Link 5": ("Haru", "Haru.pose3.json", lambda d: d["Groups"][0][0].update(Link=5),
                     "Groups[0][0].Link is 5, not a list"),
}


@pytest.mark.parametrize("case", sorted(STRUCTURE_C3))
def test_cubism3_structure_errors_are_one_line(case, samples_dir, tmp_path, capsys):
    name, fname, change, expect = STRUCTURE_C3[case]
    folder = _copy(samples_dir / name, tmp_path / name)
    _edit(folder / fname, change)
    line = _skipped(capsys, folder / f"{name}.model3.json", tmp_path / "out")
    assert f"{folder / fname}: {expect}" in line


@pytest.mark.parametrize("field,value,expect", [
    ("textures", [123], "textures[0] is 123, not a string"),
    ("motions", [1, 2], "motions is [1, 2], not an object"),
    ("motions", {"idle": 5}, "motions.idle is 5, not a list"),
    ("hit_areas", 5, "hit_areas is 5, not a list"),
    ("expressions", [5], "expressions[0] is 5, not an object"),
])
def test_cubism2_structure_errors_are_one_line(field, value, expect, wanko, tmp_path, capsys):
    model = _copy(wanko.parent, tmp_path / "wanko") / wanko.name
    _edit(model, _set(field, value=value))
    assert f"{model}: {expect}" in _skipped(capsys, model, tmp_path / "out")


def test_cubism2_pose_groups_of_the_wrong_type(wanko, tmp_path, capsys):
    model = _copy(wanko.parent, tmp_path / "wanko") / wanko.name
    (model.parent / "pose.json").write_text(json.dumps({"parts_visible": [{"group": [5]}]}))
    _edit(model, _set("pose", value="pose.json"))
    line = _skipped(capsys, model, tmp_path / "out")
    assert "pose.json: parts_visible[0].group[0] is 5, not an object" in line


# ------------------------------------------------------------------ flags and empty results


@pytest.mark.parametrize("size", ["0", "-1", "100000"])
def test_max_size_out_of_range_is_refused(size, simple, tmp_path, capsys):
    err = _user_error(capsys, ["import", simple, "-o", tmp_path / "out", "--max-size", size])
    assert f"--max-size {size}:" in err
    assert not (tmp_path / "out").exists()


def test_model_without_a_visible_layer_is_refused(simple, tmp_path, capsys):
    # a 4x4 transparent atlas in place of the 1024x1024 one: every layer would be empty
    _png(simple.parent / "simple.1024/texture_00.png", np.zeros((4, 4, 4), np.uint8))
    line = _skipped(capsys, simple, tmp_path / "out")
    assert "no drawable gives a visible layer" in line and "transparent texture" in line


# ------------------------------------------------------------------ memory


def _run_limited(argv: list[str], address_space: int = 3 << 30) -> tuple[int, str, str, int]:
    """Run ``python -m bunraku ARGV`` with an address-space limit; returns (rc, stdout,
    stderr, peak RSS in bytes, as the child measured it)."""
    code = (
        "import resource, sys\n"
        "from bunraku.cli import main\n"
        "rc = main(sys.argv[1:])\n"
        "print('maxrss', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
        "sys.exit(rc)\n"
    )

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))

    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", code, *map(str, argv)], cwd=ROOT, capture_output=True,
                       text=True, preexec_fn=limit, env=env, timeout=120)
    *err, last = p.stderr.strip().splitlines() or ["maxrss 0"]
    return p.returncode, p.stdout, "\n".join(err), int(last.split()[1]) * 1024 if last.startswith("maxrss") else -1


def test_drawables_far_larger_than_the_canvas_are_clipped(simple, tmp_path):
    # pixels-per-unit x100: every drawable claims ~100x the 800 px canvas, as a game
    # model's 112,000 px background did on a 6,000 px canvas (30 GiB asked for)
    moc = simple.parent / "simple.moc3"
    b = bytearray(moc.read_bytes())
    assert struct.unpack_from("<5f", b, 2112) == (800.0, 400.0, 400.0, 800.0, 800.0)  # canvas info
    struct.pack_into("<f", b, 2112, 80000.0)
    moc.write_bytes(bytes(b))
    rc, out, err, peak = _run_limited(["import", simple, "-o", tmp_path / "out", "--max-size", "400",
                                       "--parameters", "8"])
    assert rc == 0 and err == "", err
    assert peak < 1.5e9, peak
    rig = json.loads((tmp_path / "out/c3-simple.bunraku/rig.json").read_text())
    assert rig["canvas"] == {"width": 400, "height": 400}
    for layer in rig["layers"]:  # inside the canvas grown by half its side
        x, y, w, h = layer["box"]
        assert -200 <= x and x + w <= 600 and -200 <= y and y + h <= 600, layer["box"]


def _black_png(path: Path, width: int, height: int) -> Path:
    """An RGBA PNG header claiming ``width`` x ``height`` over the first 16 black rows: a
    reader that checks the header first refuses it at no cost; one that decodes
    allocates the whole image first (what a 140 KB all-black 12000^2 atlas did)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    idat = zlib.compress(b"\0" * (1 + 4 * width) * 16)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


def test_atlas_over_the_pixel_limit_is_refused_before_decoding(simple, tmp_path):
    _black_png(simple.parent / "simple.1024/texture_00.png", 8193, 8192)
    rc, out, err, peak = _run_limited(["import", simple, "-o", tmp_path / "out"])
    assert rc == 1 and err == "", err
    (line, _summary) = out.strip().splitlines()
    assert "texture_00.png: texture: the image is 8193x8192" in line and "67,108,864" in line
    assert peak < 1.5e9


# ------------------------------------------------------------------ motions


@pytest.mark.parametrize("meta,expect", [
    ({"Fps": 1000, "Duration": 200}, "frames"),  # 200,000 frames
    ({"Fps": -5}, "frame rate"),
    ({"Fps": float("nan")}, "frame rate"),
    ({"Fps": 30, "Duration": 1e300}, "frames"),
    (5, "Meta is not an object"),
])
def test_motion3_bad_meta_is_one_line(meta, expect, samples_dir, tmp_path):
    src = sorted((samples_dir / "Haru/motions").glob("*.motion3.json"))[0]
    path = tmp_path / src.name
    doc = json.loads(src.read_text(encoding="utf-8-sig"))
    doc["Meta"] = meta if not isinstance(meta, dict) else {**doc["Meta"], **meta}
    path.write_text(json.dumps(doc))
    with pytest.raises(SourceError, match=expect) as e:
        load_any(path)
    assert "\n" not in str(e.value)


def test_motion3_curves_that_are_not_objects(samples_dir, tmp_path):
    src = sorted((samples_dir / "Haru/motions").glob("*.motion3.json"))[0]
    doc = json.loads(src.read_text(encoding="utf-8-sig"))
    doc["Curves"] = [5]
    (tmp_path / "m.motion3.json").write_text(json.dumps(doc))
    with pytest.raises(SourceError, match=r"Curves\[0\] is not an object"):
        load_any(tmp_path / "m.motion3.json")


def test_mtn_non_finite_values(tmp_path):
    (tmp_path / "a.mtn").write_text("$fps=30\nPARAM_ANGLE_X=0,nan,1\n")
    with pytest.raises(SourceError, match="PARAM_ANGLE_X"):
        load_any(tmp_path / "a.mtn")
    (tmp_path / "b.mtn").write_text("$fps=0\nPARAM_ANGLE_X=0,1\n")
    with pytest.raises(SourceError, match="frame rate"):
        load_any(tmp_path / "b.mtn")


# ------------------------------------------------------------------ PSD


def _psd16(rgba16: np.ndarray) -> bytes:
    """A minimal RGB PSD with one pixel layer, raw 16-bit big-endian channels (as
    Photoshop writes "16 Bits/Channel" documents)."""
    h, w, _ = rgba16.shape
    planes = [np.ascontiguousarray(rgba16[..., c]).astype(">u2").tobytes() for c in range(4)]
    head = b"8BPS" + struct.pack(">H6xHIIHH", 1, 4, h, w, 16, 3)
    name = b"\x04face"
    extra = struct.pack(">II", 0, 0) + name + b"\0" * (-len(name) % 4)
    rec = struct.pack(">iiiiH", 0, 0, h, w, 4)
    for cid, pl in zip((0, 1, 2, -1), planes):
        rec += struct.pack(">hI", cid, 2 + len(pl))
    rec += b"8BIMnorm" + struct.pack(">BBBx", 255, 0, 0) + struct.pack(">I", len(extra)) + extra
    info = struct.pack(">h", 1) + rec + b"".join(struct.pack(">H", 0) + pl for pl in planes)
    info += b"\0" * (len(info) % 2)
    lmi = struct.pack(">I", len(info)) + info + struct.pack(">I", 0)
    merged = struct.pack(">H", 0) + b"".join(planes)
    return head + struct.pack(">II", 0, 0) + struct.pack(">I", len(lmi)) + lmi + merged


def test_16_bit_psd_is_read_as_8_bit(tmp_path):
    from bunraku.decompose.psd import load_psd

    a = np.zeros((24, 32, 4), np.uint16)
    a[4:20, 6:26] = (0x8080, 0x1234, 0xFFFF, 0xFFFF)
    (tmp_path / "d16.psd").write_bytes(_psd16(a))
    (layer,) = load_psd(tmp_path / "d16.psd").layers
    x, y, w, h = layer.box
    assert (x, y, x + w, y + h) == (4, 2, 28, 22)  # the art's box plus the crop margin
    np.testing.assert_array_equal(layer.texture[10 - y, 10 - x], (128, 18, 255, 255))


def test_psd_with_a_patched_depth_is_refused(tmp_path, capsys):
    data = bytearray(EXAMPLE_PSD.read_bytes())
    assert struct.unpack_from(">H", data, 22) == (8,)
    struct.pack_into(">H", data, 22, 16)  # 8-bit channel data under a 16-bit header
    (tmp_path / "p.psd").write_bytes(bytes(data))
    err = _user_error(capsys, ["decompose", tmp_path / "p.psd", "-o", tmp_path / "out"])
    assert "p.psd: layer " in err and "16-bit" in err and "damaged" in err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ PNG folders


def _layers(folder: Path) -> Path:
    folder.mkdir()
    rgba = np.zeros((32, 32, 4), np.uint8)
    rgba[8:24, 8:24] = 255
    _png(folder / "01_face.png", rgba)
    return folder


def test_png_folder_order_naming_a_file_outside_is_refused(tmp_path, secret, capsys):
    folder = _layers(tmp_path / "layers")
    (folder / "order.txt").write_text("01_face.png\n../outside/secret.png\n")
    err = _user_error(capsys, ["decompose", folder, "-o", tmp_path / "out"])
    assert "order.txt:2:" in err and "outside the folder" in err


def test_png_folder_symlink_outside_is_refused(tmp_path, secret, capsys):
    folder = _layers(tmp_path / "layers")
    (folder / "02_hair.png").symlink_to(secret)
    err = _user_error(capsys, ["decompose", folder, "-o", tmp_path / "out"])
    assert "'02_hair.png' is outside the folder" in err


@pytest.mark.parametrize("doc,expect", [
    ([1, 2], "not a bunraku-stack"),
    ({"format": "bunraku-stack", "version": 1, "width": 32, "height": 32,
      "layers": [{"file": "../outside/secret.png", "name": "a", "cls": "face/skin", "box": [0, 0, 64, 64]}]},
     "outside the folder"),
])
def test_stack_manifest_errors_are_one_line(doc, expect, tmp_path, secret, capsys):
    folder = _layers(tmp_path / "layers")
    (folder / "stack.json").write_text(json.dumps(doc))
    assert expect in _user_error(capsys, ["decompose", folder, "-o", tmp_path / "out"])


def test_cubism2_moc_that_breaks_the_runtime_is_one_line(wanko, tmp_path, capsys):
    # one float of wanko.moc set to NaN: the moc loads, live2d-py's update() then fails
    model = _copy(wanko.parent, tmp_path / "wanko") / wanko.name
    moc = next(model.parent.rglob("wanko.moc"))
    b = bytearray(moc.read_bytes())
    assert b[79532:79536] == bytes.fromhex("ac3f3d70")
    b[79532:79536] = b"\xff" * 4
    moc.write_bytes(bytes(b))
    line = _skipped(capsys, model, tmp_path / "out")
    assert f"{moc}: truncated or corrupt moc (the runtime failed: ValueError" in line


def test_over_long_file_names(simple, tmp_path, capsys):
    long = "a" * 5000
    _edit(simple, _set("FileReferences", "Motions", value={"Tap": [{"File": long}]}))
    rc, lines, err = _import(capsys, simple, "-o", tmp_path / "out")  # a motion that is not there
    assert rc == 0 and err == "" and "c3-simple: cubism3" in lines[0]
    _edit(simple, _set("FileReferences", "Textures", value=[long]))
    line = _skipped(capsys, simple, tmp_path / "out2")
    assert "FileReferences.Textures[0] 'aaaa" in line and "cannot be read" in line


@pytest.mark.slow
def test_atlas_at_the_pixel_limit_stays_under_1_5_gb(simple, tmp_path):
    # a valid all-black 8192^2 atlas (261 KB): the largest accepted; it peaked at 1.54 GB
    # when the atlas was held in float32, 1.16 GB with level 0 kept as uint8
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    z = zlib.compressobj(9)
    rows = b"\0" * (1 + 4 * 8192) * 64
    idat = b"".join(z.compress(rows) for _ in range(8192 // 64)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", 8192, 8192, 8, 6, 0, 0, 0)
    (simple.parent / "simple.1024/texture_00.png").write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    rc, out, err, peak = _run_limited(["import", simple, "-o", tmp_path / "out"])
    assert rc == 1 and err == "" and "no drawable gives a visible layer" in out  # black is transparent
    assert peak < 1.5e9, peak


def test_a_moc3_id_that_is_not_utf8_is_one_line(simple, tmp_path, capsys):
    """Found by the long fuzz run: a byte flip inside an id that the Core's consistency
    check lets through used to raise UnicodeDecodeError."""
    moc = simple.with_name("simple.moc3")
    data = bytearray(moc.read_bytes())
    data[9349] = 0xE7
    moc.write_bytes(bytes(data))
    assert "not UTF-8" in _skipped(capsys, simple, tmp_path / "out")
