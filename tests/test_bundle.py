"""The .bunraku bundle: byte-identical round trips and one clear error per malformation."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from bunraku.errors import OutputExistsError
from bunraku.example import build_example_rig, example_bundle_path
from bunraku.rig import BundleError, load, save
from bunraku.rig.bundle import schema

PY = sys.executable


def tree_bytes(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_save_load_save_is_byte_identical(tmp_path):
    rig = build_example_rig()
    save(rig, tmp_path / "a.bunraku")
    save(load(tmp_path / "a.bunraku"), tmp_path / "b.bunraku")
    a, b = tree_bytes(tmp_path / "a.bunraku"), tree_bytes(tmp_path / "b.bunraku")
    assert a.keys() == b.keys() and a == b
    # and the shipped example is what the code builds today (determinism)
    assert tree_bytes(example_bundle_path()) == a


def test_loaded_rig_equals_saved_rig(tmp_path):
    rig = build_example_rig()
    back = load(save(rig, tmp_path / "x.bunraku"))
    assert [l.id for l in back.layers] == [l.id for l in rig.layers]
    for l0, l1 in zip(rig.layers, back.layers):
        assert np.array_equal(l0.texture, l1.texture) and l0.box == l1.box
        assert np.array_equal(l0.mesh.vertices, l1.mesh.vertices)
        assert np.array_equal(l0.mesh.triangles, l1.mesh.triangles)
    for t0, t1 in zip(rig.tracks, back.tracks):
        assert np.array_equal(t0.offsets, t1.offsets) and np.array_equal(t0.keys, t1.keys)


def test_rig_json_matches_schema():
    doc = json.loads((example_bundle_path() / "rig.json").read_text())
    jsonschema.Draft202012Validator(schema()).validate(doc)


def test_refuses_to_overwrite(tmp_path):
    rig = build_example_rig()
    save(rig, tmp_path / "x.bunraku")
    with pytest.raises(OutputExistsError, match="already exists"):
        save(rig, tmp_path / "x.bunraku")
    save(rig, tmp_path / "x.bunraku", overwrite=True)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dirs left


def _edit_json(b: Path, fn):
    doc = json.loads((b / "rig.json").read_text())
    fn(doc)
    (b / "rig.json").write_text(json.dumps(doc))


def _set(path, value):
    def fn(doc):
        obj = doc
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value
    return fn


def _truncate(b: Path):
    data = (b / "rig.bin").read_bytes()
    (b / "rig.bin").write_bytes(data[: len(data) // 2])


def _nan_vertex(b: Path):
    doc = json.loads((b / "rig.json").read_text())
    acc = doc["layers"][3]["mesh"]["vertices"]
    data = bytearray((b / "rig.bin").read_bytes())
    data[acc["byte_offset"] : acc["byte_offset"] + 4] = np.array([np.nan], "<f4").tobytes()
    (b / "rig.bin").write_bytes(bytes(data))


def _bad_index(b: Path):
    doc = json.loads((b / "rig.json").read_text())
    acc = doc["layers"][0]["mesh"]["triangles"]
    data = bytearray((b / "rig.bin").read_bytes())
    data[acc["byte_offset"] : acc["byte_offset"] + 4] = np.array([99999], "<u4").tobytes()
    (b / "rig.bin").write_bytes(bytes(data))


def _garbage_png(b: Path):
    (b / "textures" / "0002.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")


def _resized_png(b: Path):
    from PIL import Image

    Image.new("RGBA", (3, 3)).save(b / "textures" / "0001.png")


MALFORMED = {
    "missing version": (lambda b: _edit_json(b, lambda d: d["asset"].pop("version")), "asset.version: missing schema version"),
    "wrong version": (lambda b: _edit_json(b, _set(["asset", "version"], 99)), "schema version 99 is not supported"),
    "bad json": (lambda b: (b / "rig.json").write_text("{nope"), "invalid JSON"),
    "count mismatch": (lambda b: _edit_json(b, _set(["layers", 2, "mesh", "vertex_count"], 7)),
                       "layers[2].mesh.vertices: shape"),
    "index out of range": (_bad_index, "layers[0].mesh.triangles: index 99999 out of range"),
    "non-finite": (_nan_vertex, "layers[3].mesh.vertices: non-finite number"),
    "texture leaves bundle": (lambda b: _edit_json(b, _set(["layers", 0, "texture"], "../../etc/passwd")),
                              "layers[0].texture: path '../../etc/passwd' leaves the bundle"),
    "truncated buffer": (_truncate, "buffer is truncated"),
    "unreadable png": (_garbage_png, "layers[2].texture: unreadable PNG"),
    "texture size": (_resized_png, "layers[1].box: texture is 3x3 but the box says"),
    "missing field": (lambda b: _edit_json(b, lambda d: d["layers"][4].pop("mesh")), "layers[4]: 'mesh' is a required property"),
    "unknown track layer": (lambda b: _edit_json(b, _set(["tracks", 0, "layer"], "ghost")), "tracks[0].layer: no layer with id 'ghost'"),
    "missing rig.json": (lambda b: (b / "rig.json").unlink(), "rig.json is missing"),
}


@pytest.fixture(scope="module")
def good_bundle(tmp_path_factory) -> Path:
    return save(build_example_rig(), tmp_path_factory.mktemp("b") / "good.bunraku")


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_bundle_errors(case, good_bundle, tmp_path):
    b = tmp_path / "bad.bunraku"
    shutil.copytree(good_bundle, b)
    breaker, expected = MALFORMED[case]
    breaker(b)
    with pytest.raises(BundleError) as e:
        load(b)
    assert expected in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("case", ["truncated buffer", "texture leaves bundle", "wrong version"])
def test_malformed_bundle_cli_exit_2(case, good_bundle, tmp_path):
    b = tmp_path / "bad.bunraku"
    shutil.copytree(good_bundle, b)
    MALFORMED[case][0](b)
    r = subprocess.run([PY, "-m", "bunraku", "info", str(b)], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(b) in lines[0] and MALFORMED[case][1] in lines[0]
