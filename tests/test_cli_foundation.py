"""CLI smoke tests for info, pose, render and loop, and their user-error paths."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from bunraku.example import build_example_rig, example_bundle_path
from bunraku.rig import load, pose

PY = sys.executable
B = str(example_bundle_path())


def run(*args):
    return subprocess.run([PY, "-m", "bunraku", *args], capture_output=True, text=True)


def test_help_everywhere():
    for cmd in ([], ["info"], ["pose"], ["render"], ["loop"]):
        r = run(*cmd, "--help")
        assert r.returncode == 0 and "usage:" in r.stdout


def test_info_json_shape():
    r = run("info", B, "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["canvas"] == {"width": 480, "height": 640}
    ids = [p["id"] for p in d["parameters"]]
    assert "ParamAngleX" in ids and len(ids) == 8
    ax = d["parameters"][ids.index("ParamAngleX")]
    assert (ax["min"], ax["default"], ax["max"], ax["keys"]) == (-30, 0, 30, [-30.0, 0.0, 30.0])
    rig = build_example_rig()
    assert len(d["layers"]) == len(rig.layers)
    for l, lj in zip(rig.layers, d["layers"]):
        assert lj["id"] == l.id and lj["class"] == l.cls and lj["box"] == list(l.box)
        assert lj["vertex_count"] == l.mesh.vertex_count and lj["triangle_count"] == l.mesh.triangle_count
        assert (example_bundle_path() / lj["texture"]).is_file()
    assert run("info", B).returncode == 0


def test_pose_json_in_canvas_pixels_draw_order():
    r = run("pose", B, "--set", "ParamAngleX=30", "--set", "ParamMouthOpenY=0.5", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)["layers"]
    rig = load(B)
    p = pose(rig, {"ParamAngleX": 30, "ParamMouthOpenY": 0.5})
    assert [l["id"] for l in out] == [rig.layers[i].id for i in p.order]
    for l in out:
        i = [x.id for x in rig.layers].index(l["id"])
        np.testing.assert_allclose(l["vertices"], rig.canvas.to_pixels(p.vertices[i]), atol=1e-3)


def test_render_and_loop(tmp_path):
    png = tmp_path / "a.png"
    r = run("render", B, "-o", str(png), "--set", "ParamAngleZ=20", "--size", "128")
    assert r.returncode == 0, r.stderr
    with Image.open(png) as im:
        assert im.size == (96, 128) and im.mode == "RGBA"
    r = run("render", B, "-o", str(png))
    assert r.returncode == 2 and "already exists" in r.stderr
    gif = tmp_path / "l.gif"
    r = run("loop", B, "--param", "ParamAngleX", "-o", str(gif), "--frames", "4", "--size", "64")
    assert r.returncode == 0, r.stderr
    assert gif.stat().st_size > 0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["info", "/nonexistent.bunraku"], "/nonexistent.bunraku: no such bundle"),
        (["render", B, "-o", "OUT.png", "--set", "ParamNope=1"], "unknown parameter 'ParamNope'"),
        (["render", B, "-o", "OUT.png", "--set", "ParamAngleX"], "expected PARAM=VALUE"),
        (["render", B, "-o", "OUT.png", "--set", "ParamAngleX=abc"], "is not a number"),
        (["render", B, "-o", "OUT.jpg"], "writes .png"),
        (["loop", B, "--param", "ParamNope", "-o", "OUT.gif"], "unknown parameter 'ParamNope'"),
        (["loop", B, "--param", "ParamAngleX", "-o", "OUT.avi"], "unsupported animation format"),
        (["pose", B, "--set", "Foo=2", "--json"], "unknown parameter 'Foo'"),
    ],
)
def test_user_errors_exit_2_one_line(args, needle, tmp_path):
    r = subprocess.run([PY, "-m", "bunraku", *args], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr
    assert not list(tmp_path.iterdir())  # nothing half-written
