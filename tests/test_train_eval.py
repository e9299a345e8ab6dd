"""Stage 2 metric, baselines, folds, packs and the training loop, on the built-in example
(a code-drawn character with an 8-parameter artist rig) and small synthetic cases."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

from bunraku.animate.data import MOVE_GATE, Character, Record, character_from_rig
from bunraku.animate.model import ModelConfig
from bunraku.bench.stage2 import evaluate, score_record, summarise
from bunraku.rig.parameters import VOCAB_8
from bunraku.train import baselines as B
from bunraku.train.eval import kfold
from bunraku.train.loop import TrainConfig, train
from bunraku.train.pack import read_pack, write_pack


@pytest.fixture(scope="module")
def example_rig():
    from bunraku.example import build_example_rig

    return build_example_rig()


@pytest.fixture(scope="module")
def example_char(example_rig):
    feats = np.random.default_rng(0).normal(size=(len(example_rig.layers), 8)).astype(np.float32)
    return character_from_rig(example_rig, "example", feats)


def _one_layer(offsets, area=None):
    n = len(offsets)
    return Character("c", "c", np.zeros((n, 2), np.float32), np.array([0, n]), ["face/skin"],
                     np.zeros((1, 2), np.float32),
                     np.ones(n, np.float32) if area is None else np.asarray(area, np.float32),
                     np.zeros((1, 4), np.float32), ["face"])


def test_metric_conventions():
    gt = np.array([[0.05, 0.0], [0.0, 0.02], [0.001, 0.0]], np.float32)  # last is below the gate
    c = _one_layer(gt)
    r = Record("ParamAngleX", 30.0, 1.0, gt)
    (t,) = score_record(c, r, gt)
    assert t.cos == pytest.approx(1.0) and t.mag == pytest.approx(1.0) and t.moving == 2
    (t,) = score_record(c, r, -2 * gt)
    assert t.cos == pytest.approx(-1.0) and t.mag == pytest.approx(2.0)
    (t,) = score_record(c, r, np.zeros_like(gt))
    assert t.cos == 0.0 and t.mag == 0.0
    # The sub-gate vertex never counts, whatever is predicted there.
    pred = gt.copy()
    pred[2] = (-1.0, 0.0)
    assert score_record(c, r, pred)[0].cos == pytest.approx(1.0)
    assert MOVE_GATE == pytest.approx(0.01)
    # Area weighting: a big-area vertex dominates.
    c2 = _one_layer(gt, area=[3.0, 1.0, 1.0])
    pred = np.array([[0.05, 0.0], [0.0, -0.02], [0, 0]], np.float32)
    (t,) = score_record(c2, r, pred)
    assert t.cos == pytest.approx(0.0) and t.cos_area == pytest.approx(0.5)


def test_summary_is_per_character_then_over_characters():
    from bunraku.bench.stage2 import Triple

    ts = [Triple("a", 0, "P", 1.0, 1.0, 1.0, 1.0, 5), Triple("a", 1, "P", 1.0, 0.0, 0.0, 1.0, 500),
          Triple("b", 0, "P", 1.0, 0.9, 0.9, 2.0, 1)]
    s = summarise(ts)
    assert s["cos_mean"] == pytest.approx((0.5 + 0.9) / 2)
    assert s["cos_median"] == pytest.approx(0.7)
    assert s["usable"] == 1 and s["mag_median"] == pytest.approx(1.5)
    assert s["per_param"]["P"]["characters"] == 2


def test_oracles_and_baselines_on_the_example(example_char):
    c = example_char
    scores = {}
    for p in (B.ZeroMotion(), B.ConstantDirection().fit([c]), B.ClassMean().fit([c]),
              B.CharacterMeanOracle(), B.TranslationOracle(), B.FFDOracle(2), B.FFDOracle(3)):
        scores[p.name] = summarise(evaluate(p, [c]))["cos_mean"]
    assert scores["zero motion"] == 0.0
    assert scores["oracle: FFD 3x3 lattice"] >= scores["oracle: FFD 2x2 lattice"] > 0.99
    assert scores["oracle: FFD 2x2 lattice"] >= scores["oracle: rigid translation per layer"]
    assert scores["oracle: rigid translation per layer"] > scores["oracle: character mean per (p, key)"]


def test_ffd_oracle_is_exact_on_bilinear_fields():
    rng = np.random.default_rng(0)
    v = rng.uniform(-0.5, 0.5, (50, 2)).astype(np.float32)
    field = np.stack([0.02 + 0.03 * v[:, 0] * v[:, 1], -0.01 + 0.02 * v[:, 1]], 1).astype(np.float32)
    c = _one_layer(field)
    c.vertices = v
    r = Record("ParamAngleX", 30.0, 1.0, field)
    np.testing.assert_allclose(B.FFDOracle(2).predict(c, r), field, atol=1e-6)


def test_area_weighted_cosine_is_nearly_density_invariant(example_rig):
    """Re-meshing every layer from 40 to 400 generated vertices (ground truth transferred
    from the artist mesh) moves the plain cosine several times more than the
    area-weighted one (measured 0.0132 against 0.0019 for the class-mean predictor)."""
    from bunraku.train.pack import generated_mesh_rig

    art = character_from_rig(example_rig, "ex", np.zeros((len(example_rig.layers), 4), np.float32))
    pred = B.ClassMean().fit([art])
    out = {}
    for budget in (40, 400):
        g = generated_mesh_rig(example_rig, budget=budget)
        c = character_from_rig(g, "ex", np.zeros((len(g.layers), 4), np.float32))
        out[budget] = summarise(evaluate(pred, [c]))
    d_plain = abs(out[400]["cos_mean"] - out[40]["cos_mean"])
    d_area = abs(out[400]["cos_area_mean"] - out[40]["cos_area_mean"])
    assert d_plain > 0.005
    assert d_area < 0.3 * d_plain


def test_kfold_keeps_groups_together():
    chars = []
    for i, g in enumerate(["haru", "haru", "mao", "wanko", "wanko", "hiyori", "mark", "rice"]):
        c = _one_layer(np.zeros((3, 2), np.float32))
        c.name, c.group = f"c{i}", g
        c.records = [Record("ParamAngleX", 30.0, 1.0, np.zeros((3, 2), np.float32))]
        chars.append(c)
    folds = kfold(chars, 3, seed=1)
    for g in {c.group for c in chars}:
        assert len({f for c, f in zip(chars, folds) if c.group == g}) == 1
    assert sorted(set(folds)) == [0, 1, 2]
    assert folds == kfold(chars, 3, seed=1)


def test_pack_round_trip(tmp_path, example_char):
    write_pack(tmp_path / "p", [example_char], "enc", "artist", {"example": "apache"})
    (c,), manifest = read_pack(tmp_path / "p")
    assert manifest["characters"][0]["licence"] == "apache"
    np.testing.assert_array_equal(c.vertices, example_char.vertices)
    np.testing.assert_array_equal(c.starts, example_char.starts)
    assert c.cls == example_char.cls
    assert [(r.param, r.q) for r in c.records] == [(r.param, r.q) for r in example_char.records]
    for a, b in zip(c.records, example_char.records):
        np.testing.assert_array_equal(np.asarray(a.offsets), b.offsets)
    np.testing.assert_allclose(c.features, example_char.features, atol=1e-2)  # float16 storage


def test_a_second_packs_copy_of_a_file_trains_but_is_never_scored(tmp_path, example_char):
    """The same character packed with artist and with generated meshes: its second copy
    is a training-only copy, so CV scores the file once, and its fold never trains on it."""
    from bunraku.train.pack import load_packs

    other = dataclasses.replace(example_char, name="other", group="other")
    write_pack(tmp_path / "a", [example_char, other], "enc", "artist", {})
    write_pack(tmp_path / "g", [example_char], "enc", "generated", {})
    chars, _ = load_packs([str(tmp_path / "a"), str(tmp_path / "g")])
    assert [(c.name, c.augmented) for c in chars] == [("example", ""), ("other", ""), ("example", "mesh:generated")]
    folds = kfold(chars, 2)
    assert folds[0] == folds[2] != folds[1]


def test_example_records_are_the_13_passes(example_char):
    keys = [(r.param, r.q) for r in example_char.records]
    assert len(keys) == 13 and {p for p, _ in keys} == set(VOCAB_8)


def test_records_are_measured_from_the_neutral_pose(samples_dir):
    """izumi is drawn with its head and body turned (default ParamAngleX = -30,
    ParamBodyAngleX = -10): measured from there, every key of its head turn moved right.
    From the neutral pose the turn goes left at negative keys and right at positive
    ones, and the character's rest geometry is that neutral pose."""
    from bunraku.animate.data import neutral_values, rig_records
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.rig.pose import pose

    (model,) = find_models(samples_dir / "izumi")
    rig, _ = to_rig(load_source(model), max_size=256)
    defaults = {p.id: p.default for p in rig.parameters}
    assert defaults["ParamAngleX"] == -30 and defaults["ParamBodyAngleX"] == -10
    neutral = neutral_values(rig)
    assert neutral["ParamAngleX"] == 0 and neutral["ParamBodyAngleX"] == 0
    assert neutral["ParamEyeLOpen"] == defaults["ParamEyeLOpen"] == 1
    recs = [r for r in rig_records(rig, ["ParamAngleX", "ParamBodyAngleX"])]
    assert {(r.param, r.q) for r in recs} >= {("ParamAngleX", -30.0), ("ParamAngleX", 30.0),
                                              ("ParamBodyAngleX", -10.0), ("ParamBodyAngleX", 10.0)}
    for r in recs:
        moving = np.linalg.norm(r.offsets, axis=1) > MOVE_GATE
        assert np.sign(r.offsets[moving, 0].mean()) == np.sign(r.q), (r.param, r.q)
    c = character_from_rig(rig, "izumi", np.zeros((len(rig.layers), 4), np.float32))
    assert np.allclose(c.vertices, np.concatenate(pose(rig, neutral).vertices), atol=1e-6)
    assert not np.allclose(c.vertices, np.concatenate([l.mesh.vertices for l in rig.layers]), atol=1e-3)


@pytest.fixture
def one_thread():
    """Byte-identical retraining is promised at one thread (``--threads 1``): with several,
    a BLAS reduction's order may vary (seen once, 14 Dec 2026)."""
    import torch

    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def test_training_learns_resumes_and_logs(tmp_path, example_char, one_thread):
    cfg = ModelConfig(d_model=32, n_blocks=1, appearance_dim=8)
    tc = TrainConfig(epochs=2, batch=4, lr=3e-3, seed=0, max_vertices=12, max_layers=10, max_tokens=100,
                     threads=1)
    model, info = train([example_char], list(VOCAB_8), cfg, tc, out_dir=tmp_path / "run", progress=False)
    rows = list(csv.DictReader(open(tmp_path / "run" / "train_log.csv")))
    assert len(rows) == info["steps"] == 8
    assert all(int(r["tokens"]) <= 4 * 100 for r in rows)
    # Same seed, same weights.
    again, _ = train([example_char], list(VOCAB_8), cfg, tc, progress=False)
    for a, b in zip(model.state_dict().values(), again.state_dict().values()):
        assert np.array_equal(a.numpy(), b.numpy())
    # Resuming a finished 2-epoch run for 4 epochs continues from its state.
    longer = dataclasses.replace(tc, epochs=4)
    _, info2 = train([example_char], list(VOCAB_8), cfg, longer, out_dir=tmp_path / "run", resume=True,
                     progress=False)
    assert info2["steps"] == 16
    assert len(list(csv.DictReader(open(tmp_path / "run" / "train_log.csv")))) == 16
    # Learning: fitting one character for a few steps lowers its loss.
    fit = dataclasses.replace(tc, epochs=12, max_vertices=None, max_layers=None, max_tokens=None, batch=13)
    train([example_char], list(VOCAB_8), cfg, fit, out_dir=tmp_path / "fit", progress=False)
    losses = [float(r["loss"]) for r in csv.DictReader(open(tmp_path / "fit" / "train_log.csv"))]
    assert np.mean(losses[-3:]) < 0.8 * losses[0]


def test_cross_validation_scores_every_method_on_held_out_groups(example_rig, example_char):
    from bunraku.corpus.augment import mirror
    from bunraku.train.eval import cross_validate

    m = mirror(example_rig)
    other = character_from_rig(m, "mirrored", example_char.features)
    other.group = "other"
    cfg = ModelConfig(d_model=16, n_blocks=1, appearance_dim=8)
    tc = TrainConfig(epochs=1, batch=8, max_vertices=6, max_tokens=80)
    res = cross_validate([example_char, other], list(VOCAB_8), {"joint": cfg}, tc, k=2, progress=False,
                         rigs={"example": example_rig})
    assert sorted(map(len, res["folds"])) == [1, 1]
    # Pixels are scored where a rig is given: the example, not its mirror.
    assert set(res["pixels"]) == set(res["methods"])
    assert all(s["characters"] == 1 for s in res["pixels"].values())
    assert res["pixels"]["oracle: FFD 3x3 lattice"]["score_mean"] > res["pixels"]["zero motion"]["score_mean"] == 0
    assert {"joint", "zero motion", "oracle: FFD 2x2 lattice"} <= set(res["methods"])
    assert all(s["characters"] == 2 for s in res["methods"].values())
    assert res["methods"]["oracle: FFD 2x2 lattice"]["cos_mean"] > 0.99


def test_motion_prior_is_the_class_mean_and_travels_with_the_checkpoint(tmp_path, example_char):
    from bunraku.animate.checkpoint import PRIOR, load, save
    from bunraku.animate.prior import MotionPrior
    from bunraku.bench.stage2 import ModelPredictor
    from bunraku.errors import UserError

    c = example_char
    prior = MotionPrior.fit([c])
    again = MotionPrior.from_json(prior.to_json())
    cm = B.ClassMean().fit([c])
    for r in c.records:
        v = prior.layer_vectors(c, r.param, r.qbar)
        np.testing.assert_array_equal(v, again.layer_vectors(c, r.param, r.qbar))
        np.testing.assert_array_equal(np.repeat(v, np.diff(c.starts), axis=0), cm.predict(c, r))
    # A prior-taking model is trained with the prior of its training characters, saved with
    # it, and refuses to load without it.
    cfg = ModelConfig(d_model=32, n_blocks=1, appearance_dim=8, class_dim=4, motion_prior=True)
    tc = TrainConfig(epochs=1, batch=4, lr=1e-3, max_vertices=8, max_tokens=100, balanced=True)
    model, _ = train([c], list(VOCAB_8), cfg, tc, progress=False)
    assert model.prior is not None
    save(tmp_path / "ck", model, list(VOCAB_8), "test-encoder")
    ck = load(tmp_path / "ck")
    r = c.records[0]
    np.testing.assert_allclose(ModelPredictor(ck.model, ck.vocab).predict(c, r),
                               ModelPredictor(model, list(VOCAB_8)).predict(c, r), atol=1e-6)
    (tmp_path / "ck" / PRIOR).unlink()
    with pytest.raises(UserError, match="prior.json"):
        load(tmp_path / "ck")
