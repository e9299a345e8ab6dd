"""The layer recogniser (``bunraku.recognize``): labels from pixels, how they combine with
names, the shipped weights, and the commands that use them."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from bunraku.cli import main
from bunraku.errors import UserError
from bunraku.recognize import label_rig
from bunraku.recognize.features import N_BASE, overlaps, rasterise, stack_features
from bunraku.recognize.labels import Recognition, choose, names_trusted, sided
from bunraku.recognize.model import DEFAULT_PATH, STEMS, load, stem_of
from bunraku.rig.bundle import load as load_bundle
from bunraku.rig.taxonomy import SUBCLASSES


@pytest.fixture(scope="module")
def example_rig():
    from bunraku.decompose.load import load_layer_stack
    from bunraku.example import files
    from bunraku.pipeline import rig_from_stack

    rig, _, _ = rig_from_stack(load_layer_stack(files.example_psd_path()))
    return rig


def _stripped(rig):
    return dataclasses.replace(rig, layers=[dataclasses.replace(l, name=f"Layer {i + 1}", part="",
                                                                cls="torso/accessory")
                                            for i, l in enumerate(rig.layers)])


def test_stems_cover_the_taxonomy():
    assert {stem_of(s) for s in SUBCLASSES} == set(STEMS)
    assert all(sided(s, 0.1, None) in SUBCLASSES for s in STEMS)


def test_sides_are_the_characters():
    # the character's left is on the viewer's right; face parts are read against the face
    face = (0.2, 0.0, 0.4, 0.2)  # centre x = 0.3 (character frame)
    assert sided("eyes/iris", 0.35, face) == "eyes/iris_l"
    assert sided("eyes/iris", 0.25, face) == "eyes/iris_r"
    assert sided("arms/hand", 0.25, face) == "arms/hand_l"  # arms: against the body's axis (x = 0)
    assert sided("arms/hand", -0.01, face) == "arms/hand_r"
    assert sided("mouth/lips", -0.5, face) == "mouth/lips"


def _rec(subclasses, probs):
    p = np.zeros((len(subclasses), len(STEMS)), np.float32)
    for i, (s, q) in enumerate(zip(subclasses, probs)):
        p[i, STEMS.index(stem_of(s))] = q
        p[i, STEMS.index("torso/accessory") if stem_of(s) != "torso/accessory" else 0] += 1 - q
    return Recognition(p, list(subclasses), p.max(axis=1), None)


def test_choose_modes():
    rec = _rec(["eyes/iris_l", "mouth/lips", "hair/back"], [0.9, 0.95, 0.97])
    names = ["eyes/iris_l", None, "eyes/brow_l"]
    assert [l.subclass for l in choose("names", names, rec)] == ["eyes/iris_l", "torso/accessory", "eyes/brow_l"]
    assert [(l.subclass, l.source) for l in choose("pixels", names, rec)] == [
        ("eyes/iris_l", "pixels"), ("mouth/lips", "pixels"), ("hair/back", "pixels")]
    # agreeing: both; no parse: pixels; one name the pixels contradict is kept
    assert [(l.subclass, l.source) for l in choose("auto", names, rec)] == [
        ("eyes/iris_l", "both"), ("mouth/lips", "pixels"), ("eyes/brow_l", "name")]


def test_auto_distrusts_names_the_pixels_contradict_wholesale():
    pixels = ["eyes/iris_l", "mouth/lips", "hair/back", "face/skin", "torso/body", "arms/hand_l"]
    rec = _rec(pixels, [0.9] * 6)
    shuffled = ["mouth/lips", "hair/back", "face/skin", "torso/body", "arms/hand_l", "eyes/iris_l"]
    assert not names_trusted(shuffled, rec)
    assert [l.subclass for l in choose("auto", shuffled, rec)] == pixels
    # most names right, one wrong: the names stand
    mostly = pixels[:5] + ["eyes/brow_l"]
    assert names_trusted(mostly, rec)
    assert [l.subclass for l in choose("auto", mostly, rec)] == mostly


def test_descriptors_are_pixels_only_and_deterministic(example_rig):
    tex = [l.texture for l in example_rig.layers]
    boxes = [l.box for l in example_rig.layers]
    a = stack_features(tex, boxes, example_rig.canvas.width, example_rig.canvas.height)
    b = stack_features(tex, boxes, example_rig.canvas.width, example_rig.canvas.height)
    assert a.base.shape == (len(tex), N_BASE) and np.isfinite(a.base).all()
    np.testing.assert_array_equal(a.base, b.base)
    # a layer that covers another: the overlap is the covered fraction
    r = [rasterise(np.full((10, 10, 4), 255, np.uint8), (0, 0, 10, 10), 1.0),
         rasterise(np.full((10, 5, 4), 255, np.uint8), (5, 0, 5, 10), 1.0)]
    cov = overlaps(r)
    assert cov[0, 1] == pytest.approx(0.5) and cov[1, 0] == pytest.approx(1.0) and cov[0, 0] == 0


def test_shipped_recogniser_loads_and_refuses_other_files(tmp_path):
    rec = load()
    assert rec.first.members and rec.second.members
    assert "live2d-original" not in rec.record.get("left_out", [])
    assert DEFAULT_PATH.stat().st_size < 2 * 2**20
    bad = tmp_path / "x.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(UserError, match="x.safetensors"):
        load(bad)
    with pytest.raises(UserError, match="no recogniser"):
        load(tmp_path / "missing")


def test_stripped_example_is_recognised_from_pixels(example_rig):
    """The built-in character (drawn in code, never trained on) with every name stripped:
    its face, eyes and mouth are found from pixels alone."""
    named = example_rig
    labelled, labels = label_rig(_stripped(named), "auto")
    assert all(l.source == "pixels" for l in labels)
    truth = {l.id: l.cls for l in named.layers}
    got = {l.id: l.cls for l in labelled.layers}
    groups = {"eyes": 0, "mouth": 0, "face": 0}
    hits = {"eyes": 0, "mouth": 0, "face": 0}
    for lid, t in truth.items():
        g = t.split("/")[0]
        if g in groups:
            groups[g] += 1
            hits[g] += got[lid].split("/")[0] == g
    assert all(groups.values())
    for g in groups:
        assert hits[g] / groups[g] >= 0.5, (g, hits, groups, got)
    # labels with names as drawn: every parsed name kept
    kept, labels = label_rig(named, "auto")
    assert [l.cls for l in kept.layers] == [l.cls for l in named.layers] or any(x.source == "pixels" for x in labels)
    assert set(kept.meta["labels"]) == {l.id for l in named.layers}


def test_animate_labels_option_and_info(tmp_path, capsys):
    from bunraku.example import files

    out = tmp_path / "p.bunraku"
    assert main(["animate", str(files.example_psd_path()), "-o", str(out), "--labels", "pixels"]) == 0
    rig = load_bundle(out)
    assert {v["source"] for v in rig.meta["labels"].values()} == {"pixels"}
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert all(l["label"]["source"] == "pixels" and 0 <= l["label"]["confidence"] <= 1 for l in d["layers"])
    assert main(["info", str(out)]) == 0
    assert "pixels 0." in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:  # argparse: usage and one error line
        main(["animate", str(files.example_psd_path()), "-o", str(tmp_path / "q"), "--labels", "bogus"])
    assert e.value.code == 2


def test_a_few_names_of_one_part_are_judged_one_by_one():
    # five layers named "hair": no pairing test is possible; the names stand unless most
    # of them are contradicted
    rec = _rec(["hair/front"] * 4 + ["face/skin"], [0.9] * 5)
    assert names_trusted(["hair/front"] * 5, rec)  # one of five contradicted
    rec2 = _rec(["eyes/iris_l"] * 5, [0.99] * 5)
    assert not names_trusted(["hair/front"] * 5, rec2)


def test_training_is_deterministic_and_learns_the_example(example_rig, tmp_path):
    from bunraku.recognize.labels import recognise_described
    from bunraku.recognize.model import to_tensors
    from bunraku.train.recognizer import FitConfig, card, fit, rows_of

    rows = [rows_of(example_rig, "example", "example", v, seed=0) for v in ("as-drawn", "mirrored", "recoloured")]
    assert (rows[0].stem >= 0).all()  # every example layer has a name the rules read
    # the mirrored copy swaps sides, never parts
    assert [stem_of(c) for c in rows[1].cls] == [stem_of(c) for c in rows[0].cls]
    assert rows[1].cls != rows[0].cls
    cfg = FitConfig(epochs=40, seeds=(0,))
    a, b = fit(rows, cfg), fit(rows, cfg)
    ta, tb = to_tensors(a)[0], to_tensors(b)[0]
    assert ta.keys() == tb.keys() and all(np.array_equal(ta[k], tb[k]) for k in ta)
    # it fits what it saw (a smoke check of the loop, not a quality figure)
    got = recognise_described(a, rows[0].base, rows[0].cover, rows[0].phi).subclass
    assert np.mean([stem_of(g) == stem_of(t) for g, t in zip(got, rows[0].cls)]) > 0.6
    text = card({"characters": ["example"], "groups": 1, "layers": 25, "variants": ["as-drawn"],
                 "left_out": [], "command": "bunraku train-recognizer X -o Y"},
                {"cv pixels": {"layers": 1, "stem_top1": 0.5, "side": 1.0, "face skin": 1.0, "eyes": 0.5,
                               "brows": 0.0, "mouth": 1.0, "hair": 0.5, "torso": 0.5}})
    assert "| cv pixels | 1 | 0.500 |" in text and "bunraku train-recognizer X -o Y" in text


def test_train_recognizer_command(tmp_path, capsys):
    from bunraku.example import example_bundle_path

    out = tmp_path / "rec"
    # the example is not a Live2D original: a shipped model may not learn from it
    assert main(["train-recognizer", str(example_bundle_path()), "-o", str(out)]) == 2
    assert "no bundle to train the recogniser on" in capsys.readouterr().err
    assert not out.exists()
    assert main(["train-recognizer", str(example_bundle_path()), "-o", str(out), "--all-licences"]) == 0
    rec = load(out)
    assert rec.record["characters"] == ["example"] and "train-recognizer" in (out / "MODEL_CARD.md").read_text()
    assert main(["train-recognizer", str(example_bundle_path()), "-o", str(out), "--all-licences"]) == 2
    (tmp_path / "bad.json").write_text("[")
    assert main(["train-recognizer", str(example_bundle_path()), "-o", str(out), "--all-licences", "--force",
                 "--card-results", str(tmp_path / "bad.json")]) == 2
    assert "not a readable JSON file" in capsys.readouterr().err


def test_info_ignores_a_malformed_label_record(tmp_path, capsys):
    from bunraku.example import example_bundle_path
    from bunraku.rig.bundle import save

    rig = load_bundle(example_bundle_path())
    lid = rig.layers[0].id
    odd = {lid: "pixels", rig.layers[1].id: {"source": "name", "confidence": True}, "x": [1]}
    save(dataclasses.replace(rig, meta={**rig.meta, "labels": odd}), tmp_path / "b.bunraku")
    assert main(["info", str(tmp_path / "b.bunraku"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    # nothing usable recorded: labelled afresh, as animate --labels auto would
    assert all(l["label"]["source"] in ("name", "pixels", "both") for l in d["layers"])
