"""``bunraku export``: the three formats, --force, one-line errors."""

from __future__ import annotations

import pytest

from bunraku.cli import main
from bunraku.example import example_bundle_path


def test_cli_formats(tmp_path, capsys):
    bundle = str(example_bundle_path())
    out = tmp_path / "model"
    assert main(["export", bundle, "--to", "cubism", "-o", str(out), "--verify", "20"]) == 0
    text = capsys.readouterr().out
    assert "official Cubism Core: moc3 version 1, 25 drawables" in text
    assert "random x20: max vertex error 0.0" in text
    assert (out / "example.moc3").is_file() and (out / "example.model3.json").is_file()
    assert main(["export", bundle, "--to", "cubism", "-o", str(out)]) == 2
    assert "already exists (pass --force" in capsys.readouterr().err
    assert main(["export", bundle, "--to", "cubism", "-o", str(out), "--force", "--name", "mika"]) == 0
    assert (out / "mika.moc3").is_file() and not (out / "example.moc3").exists()
    assert main(["export", bundle, "--to", "inochi2d", "-o", str(tmp_path)]) == 0
    assert main(["export", bundle, "--to", "psd", "-o", str(tmp_path)]) == 0
    assert (tmp_path / "example.inp").is_file() and (tmp_path / "example.psd").is_file()
    assert main(["export", bundle, "--to", "psd", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "example.psd: already exists" in err


def test_cli_bad_bundle(tmp_path, capsys):
    assert main(["export", str(tmp_path / "none.bunraku"), "--to", "cubism", "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bunraku: error:") and err.count("\n") == 1


def test_a_layer_larger_than_a_page_is_scaled_down_to_fit(tmp_path, capsys):
    """Real game models carry effect layers larger than the canvas (9359x7699 px was seen):
    the export scales such a layer down into one page, names it in a warning, and the
    official Core still poses the model exactly; ``--atlas`` sets the page size."""
    import json

    import numpy as np

    from bunraku.cubism.core import CubismModel
    from bunraku.rig import Canvas, Layer, Mesh, Rig, save

    cv = Canvas(3000, 400)
    tex = np.zeros((300, 2900, 4), np.uint8)
    tex[..., 0], tex[..., 3] = 200, 255
    tex[:, ::7, 3] = 0  # transparent stripes: the scaled texture must not darken at their edges
    px = np.array([[50, 50], [2950, 50], [2950, 350], [50, 350]], float)
    layer = Layer("wide", "wide effect", "torso/accessory", tex, (50, 50, 2900, 300),
                  Mesh(cv.to_frame(px), [[0, 1, 2], [0, 2, 3]], [[0, 0], [1, 0], [1, 1], [0, 1]]))
    bundle = tmp_path / "wide.bunraku"
    save(Rig(cv, [layer], []), bundle)
    out = tmp_path / "small"
    assert main(["export", str(bundle), "--to", "cubism", "-o", str(out), "--atlas", "2048", "--verify", "5"]) == 0
    cap = capsys.readouterr()
    assert "layer 'wide': texture 2900x300 scaled down to 2032x210 to fit a 2048x2048 atlas page" in cap.err
    assert "max vertex error 0.0000 px" in cap.out
    model3 = json.loads((out / "wide.model3.json").read_text())
    assert model3["FileReferences"]["Textures"] == ["wide.2048/texture_00.png"]
    from PIL import Image

    page = np.asarray(Image.open(out / "wide.2048" / "texture_00.png"))
    seen = page[..., 3] > 0
    assert seen.sum() > 0.5 * 2032 * 210 and np.abs(page[seen, 0].astype(int) - 200).max() <= 1  # no dark fringe
    assert CubismModel.from_file(out / "wide.moc3").drawable_count == 1
    # at the default 4096 it fits as it is: no warning
    assert main(["export", str(bundle), "--to", "cubism", "-o", str(tmp_path / "big")]) == 0
    assert "scaled down" not in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # argparse: one line naming the choices
        main(["export", str(bundle), "--to", "cubism", "-o", str(tmp_path / "x"), "--atlas", "1000"])
    assert e.value.code == 2 and "choose from 2048, 4096, 8192" in capsys.readouterr().err
