"""``bunraku mesh LAYER.png``."""

from __future__ import annotations

import json

import cv2
import numpy as np
from PIL import Image

from bunraku.cli import main
from bunraku.mesh import mesh_from_alpha
from bunraku.mesh.overlay import OVERLAY_SIDE


def write_layer(path, w=160, h=100):
    rgba = np.zeros((h, w, 4), np.uint8)
    cv2.ellipse(rgba, (80, 50), (60, 30), 10, 0, 360, (220, 120, 60, 255), -1, cv2.LINE_AA)
    Image.fromarray(rgba).save(path)
    return rgba


def test_mesh_json_and_overlay(tmp_path, capsys):
    rgba = write_layer(tmp_path / "layer.png")
    out = tmp_path / "overlay.png"
    assert main(["mesh", str(tmp_path / "layer.png"), "-o", str(out), "--json",
                 "--budget", "60", "--seed", "3"]) == 0
    d = json.loads(capsys.readouterr().out)
    m = mesh_from_alpha(rgba[:, :, 3], budget=60, seed=3)
    np.testing.assert_allclose(d["vertices_px"], m.vertices_px, atol=1e-4)
    assert d["triangles"] == m.triangles.tolist()
    assert d["stats"]["coverage"] == 1.0 and d["stats"]["vertices"] == m.vertex_count <= 60
    img = np.asarray(Image.open(out))
    assert img.shape == (OVERLAY_SIDE * 100 // 160, OVERLAY_SIDE, 3)
    # edges are drawn in cyan over the layer
    assert ((img[:, :, 0] < 60) & (img[:, :, 2] > 200)).sum() > 1000


def test_mesh_text_summary_and_refusals(tmp_path, capsys):
    write_layer(tmp_path / "layer.png")
    assert main(["mesh", str(tmp_path / "layer.png")]) == 0
    assert "coverage 1.0000" in capsys.readouterr().out
    out = tmp_path / "o.png"
    out.write_bytes(b"mine")
    assert main(["mesh", str(tmp_path / "layer.png"), "-o", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err and out.read_bytes() == b"mine"
    assert main(["mesh", str(tmp_path / "layer.png"), "-o", str(out), "--force"]) == 0
    assert main(["mesh", str(tmp_path / "missing.png")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "bad.png").write_bytes(b"not an image")
    assert main(["mesh", str(tmp_path / "bad.png")]) == 2
    assert main(["mesh", str(tmp_path / "layer.png"), "-o", str(tmp_path / "o.jpg")]) == 2
    assert main(["mesh", str(tmp_path / "layer.png"), "--budget", "2"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.png", "layer.png", "o.png"]


def test_empty_layer_warns_in_one_line(tmp_path, capsys):
    Image.fromarray(np.zeros((20, 30, 4), np.uint8)).save(tmp_path / "empty.png")
    assert main(["mesh", str(tmp_path / "empty.png"), "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["vertices_px"] == []
    assert cap.err.count("\n") == 1 and "warning" in cap.err and "empty mesh" in cap.err
