"""``bunraku animate`` / ``bunraku rig`` with the shipped checkpoint on the built-in
example, and ``bunraku corpus pack`` / ``train`` / ``eval`` end to end on tiny settings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bunraku.animate.checkpoint import DEFAULT_DIR, load
from bunraku.animate.structural import STRUCTURAL_PARAMS
from bunraku.cli import main
from bunraku.rig.bundle import load as load_bundle
from bunraku.rig.parameters import VOCAB_8


@pytest.fixture(scope="module")
def example_paths():
    from bunraku.example import files

    return files.example_psd_path(), files.example_bundle_path()


def test_shipped_checkpoint_is_complete_and_small():
    ck = load()
    assert ck.vocab == list(VOCAB_8)
    size = sum(p.stat().st_size for p in DEFAULT_DIR.iterdir() if p.is_file())
    assert size <= 25 * 2**20
    card = (DEFAULT_DIR / "MODEL_CARD.md").read_text()
    assert "bunraku train" in card and "live2d-original" in card


def test_animate_psd_writes_all_13_passes(tmp_path, example_paths, capsys):
    psd, _ = example_paths
    out = tmp_path / "a.bunraku"
    assert main(["animate", str(psd), "-o", str(out)]) == 0
    rig = load_bundle(out)
    params = {t.parameter for t in rig.tracks}
    sway = {"ParamHairFront", "ParamHairSide", "ParamHairBack"}  # bunraku.animate.sway, for physics
    built = set(STRUCTURAL_PARAMS)  # bunraku.animate.structural: gaze, brows, breath, body lean
    assert params == set(VOCAB_8) | sway | built
    keys = {(t.parameter, float(k)) for t in rig.tracks for k in t.keys if t.parameter in VOCAB_8}
    p = {q.id: q for q in rig.parameters}
    non_rest = {(pid, k) for pid, k in keys if abs(k - p[pid].default) > 1e-9}
    assert len(non_rest) == 13
    moved = max(float(np.abs(t.offsets).max()) for t in rig.tracks)
    assert moved > 1e-3  # something visibly moves (frame units)
    # Same input -> byte-identical output.
    out2 = tmp_path / "b.bunraku"
    assert main(["animate", str(psd), "-o", str(out2)]) == 0
    assert (out / "rig.bin").read_bytes() == (out2 / "rig.bin").read_bytes()
    # Existing output without --force is refused with one line.
    assert main(["animate", str(psd), "-o", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_animate_bundle_keep_mesh(tmp_path, example_paths):
    _, bundle = example_paths
    src = load_bundle(bundle)
    out = tmp_path / "k.bunraku"
    assert main(["animate", str(bundle), "-o", str(out), "--keep-mesh"]) == 0
    rig = load_bundle(out)
    for a, b in zip(src.layers, rig.layers):
        np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)


def test_flat_image_and_bad_inputs_are_one_line_errors(tmp_path, capsys):
    from PIL import Image

    import bunraku.decompose as dec

    flat = tmp_path / "flat.png"
    Image.fromarray(np.zeros((8, 8, 4), np.uint8)).save(flat)
    if getattr(dec, "decompose_image", None) is None:
        assert main(["animate", str(flat), "-o", str(tmp_path / "o.bunraku")]) == 2
        assert "needs Stage 1" in capsys.readouterr().err
    assert main(["animate", str(tmp_path / "missing.psd"), "-o", str(tmp_path / "o.bunraku")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["animate", str(flat), "-o", str(tmp_path / "o.bunraku"), "--checkpoint", str(tmp_path)]) == 2


def test_rig_writes_bundle_and_preview(tmp_path, example_paths):
    psd, _ = example_paths
    out, mp4 = tmp_path / "r.bunraku", tmp_path / "r.mp4"
    assert main(["rig", str(psd), "-o", str(out), "--preview", str(mp4), "--size", "128"]) == 0
    assert load_bundle(out).tracks and mp4.stat().st_size > 1000


def test_pack_train_eval_end_to_end(tmp_path, example_paths, capsys):
    _, bundle = example_paths
    pack = tmp_path / "pack"
    assert main(["corpus", "pack", str(bundle), "-o", str(pack)]) == 0
    manifest = json.loads((pack / "manifest.json").read_text())
    assert manifest["encoder"] == "efficientnet-lite0" and len(manifest["characters"]) == 1
    ck = tmp_path / "ck"
    assert main(["train", "--pack", str(pack), "-o", str(ck), "--d-model", "32", "--blocks", "1",
                 "--epochs", "1", "--max-vertices", "8", "--max-tokens", "200"]) == 0
    assert (ck / "MODEL_CARD.md").is_file() and load(ck).model.cfg.d_model == 32
    ens = tmp_path / "ens"
    assert main(["train", "--pack", str(pack), "-o", str(ens), "--d-model", "32", "--blocks", "0",
                 "--epochs", "1", "--max-vertices", "8", "--max-tokens", "200", "--members", "2", "--seed", "5"]) == 0
    assert len(load(ens).model.members) == 2 and (ens / "train_log_member1.csv").is_file()
    assert "an ensemble of 2 such models, trained alike from seeds 5, 6" in (ens / "MODEL_CARD.md").read_text()
    group = manifest["characters"][0]["group"]
    capsys.readouterr()
    for bad, says in ((["--exclude", "nosuchgroup"], "no character of group nosuchgroup"),
                      (["--exclude", group], "leaves no character")):
        assert main(["train", "--pack", str(pack), "-o", str(tmp_path / "ck2"), "--epochs", "1", *bad]) == 2
        assert says in capsys.readouterr().err
    assert not (tmp_path / "ck2").exists()
    capsys.readouterr()
    sheets = tmp_path / "sheets"
    assert main(["eval", "--checkpoint", str(ck), str(bundle), "--json", "--layers", "eyes",
                 "--sheets", str(sheets)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["characters"] == 1 and -1.0 <= s["cos_mean"] <= 1.0
    assert set(s["per_param"]) <= set(VOCAB_8)
    # The pixel score beside the cosine, and one contact sheet for the character.
    assert s["pixels"]["characters"] == 1 and s["pixels"]["score_mean"] <= 1.0
    assert set(s["pixels"]["per_group"]) <= {"head", "body", "blink", "mouth", "other"}
    assert [p.suffix for p in sheets.iterdir()] == [".png"]
    # A second run does not replace the sheets unasked; --force does.
    assert main(["eval", "--checkpoint", str(ck), str(bundle), "--sheets", str(sheets)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(ck), str(bundle), "--sheets", str(sheets), "--force"]) == 0
    assert "pixel change reproduced" in capsys.readouterr().out
    assert main(["eval", "--checkpoint", str(ck), str(bundle), "--sheets", str(sheets), "--no-pixels"]) == 2
