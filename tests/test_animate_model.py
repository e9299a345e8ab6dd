"""The Stage 2 transformer: sizes, masks, equivariance, loss, checkpoints, appearance."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from bunraku.animate.checkpoint import load, save, warm_start
from bunraku.animate.model import (
    AMPLITUDE_FLOOR,
    KeyposeEnsemble,
    KeyposeTransformer,
    ModelConfig,
    count_parameters,
    displacement,
    displacement_loss,
    layer_slot,
    stage2_loss,
)
from bunraku.errors import UserError
from bunraku.rig.parameters import VOCAB_8, VOCAB_24

TINY = ModelConfig(d_model=32, n_blocks=2, n_heads=4, appearance_dim=8, layer_slots=6)


def _inputs(layer_sizes, seed=0, A=8):
    g = torch.Generator().manual_seed(seed)
    T = sum(layer_sizes)
    v = torch.rand(1, T, 2, generator=g) * 2 - 1
    tl = torch.cat([torch.full((n,), i) for i, n in enumerate(layer_sizes)])[None]
    valid = torch.ones(1, T, dtype=torch.bool)
    feats = torch.randn(1, len(layer_sizes), A, generator=g)
    return v, tl, valid, torch.tensor([len(layer_sizes)]), feats, torch.tensor([2]), torch.tensor([0.5])


def test_paper_sizes_are_the_default():
    assert count_parameters(KeyposeTransformer()) == 5_145_347
    two = dataclasses.replace(ModelConfig(), head_layers=2)
    assert count_parameters(KeyposeTransformer(two)) == 5_013_763
    assert ModelConfig().d_model == 256 and ModelConfig().n_blocks == 6 and ModelConfig().n_heads == 4


def test_token_permutation_equivariance():
    torch.manual_seed(0)
    m = KeyposeTransformer(TINY).eval()
    args = _inputs([5, 7, 4])
    perm = torch.randperm(16)
    with torch.no_grad():
        u, s = m(*args)
        pargs = (args[0][:, perm], args[1][:, perm], args[2][:, perm], *args[3:])
        pu, ps = m(*pargs)
    torch.testing.assert_close(pu, u[:, perm], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(ps, s[:, perm], atol=1e-5, rtol=1e-4)


def test_per_layer_mask_isolates_layers_and_joint_does_not():
    torch.manual_seed(0)
    joint = KeyposeTransformer(TINY).eval()
    per = KeyposeTransformer(dataclasses.replace(TINY, per_layer=True)).eval()
    per.load_state_dict(joint.state_dict())
    args = list(_inputs([6, 6]))
    moved = list(args)
    moved[0] = args[0].clone()
    moved[0][:, 6:] += 0.3  # move only layer 1
    with torch.no_grad():
        for model, same in ((per, True), (joint, False)):
            u0, _ = model(*args)
            u1, _ = model(*moved)
            close = torch.allclose(u0[:, :6], u1[:, :6], atol=1e-6)
            assert close == same


def test_padding_never_leaks_between_characters():
    torch.manual_seed(0)
    for cfg in (TINY, dataclasses.replace(TINY, per_layer=True)):
        m = KeyposeTransformer(cfg).eval()
        a = _inputs([4, 3], seed=1)
        b = _inputs([5, 5, 2], seed=2)
        T = 12
        def pad(x, fill):
            out = torch.full((1, T) + x.shape[2:], fill, dtype=x.dtype)
            out[:, : x.shape[1]] = x
            return out
        feats = torch.zeros(2, 3, 8)
        feats[0, :2], feats[1] = a[4][0], b[4][0]
        batch = (
            torch.cat([pad(a[0], 0.0), b[0]]), torch.cat([pad(a[1], -1), b[1]]),
            torch.cat([pad(a[2], False), b[2]]), torch.tensor([2, 3]), feats,
            torch.tensor([2, 2]), torch.tensor([0.5, 0.5]),
        )
        with torch.no_grad():
            ua, _ = m(*a)
            ub, _ = m(*b)
            ubatch, _ = m(*batch)
        torch.testing.assert_close(ubatch[0, :7], ua[0], atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(ubatch[1], ub[0], atol=1e-5, rtol=1e-4)


def test_layer_slots_keep_relative_depth_beyond_the_table():
    s = layer_slot(torch.arange(5), torch.tensor(5), 28)
    assert s.tolist() == [0, 1, 2, 3, 4]
    s = layer_slot(torch.arange(125), torch.tensor(125), 28)
    assert s.min() == 0 and s.max() == 27 and bool((s[1:] >= s[:-1]).all())


def test_loss_is_zero_at_the_target_and_positive_elsewhere():
    target = torch.tensor([[[0.02, -0.01], [0.01, 0.0], [0.0, 0.0]]])
    amp = torch.tensor([[0.02, 0.02, 0.0]])
    valid = torch.tensor([[True, True, True]])
    a = amp.clamp(min=AMPLITUDE_FLOOR)
    u = (target / a[..., None]).clamp(-1, 1)
    s = torch.log(a)
    assert float(stage2_loss(u, s, target, amp, valid)) == pytest.approx(0.0, abs=1e-7)
    assert float(stage2_loss(-u, s + 1, target, amp, valid)) > 0.5
    torch.testing.assert_close(displacement(u, s)[0, :2], target[0, :2])
    # ρ weighting keeps unit mean weight, so a uniform error costs the same.
    assert float(stage2_loss(u, s + 1, target, amp, valid, rho=0.5)) == pytest.approx(
        float(stage2_loss(u, s + 1, target, amp, valid)), rel=1e-5)


def test_displacement_term_scores_the_field_in_frame_units():
    # Two layers of one sample, one moving twice as far as the other; still padding.
    target = torch.tensor([[[0.04, 0.0], [0.02, 0.0], [0.0, 0.0]]])
    amp = torch.tensor([[0.04, 0.02, 0.0]])
    valid = torch.tensor([[True, True, False]])
    a = amp.clamp(min=AMPLITUDE_FLOOR)
    u, s = (target / a[..., None]).clamp(-1, 1), torch.log(a)
    m = valid.float()
    assert float(displacement_loss(u, s, target, a, m)) == pytest.approx(0.0, abs=1e-7)
    # An error of 0.01 (x) on the small layer: 0.01 / (2 moving tokens x the largest amplitude 0.04).
    s2 = s.clone()
    s2[0, 1] = torch.log(torch.tensor(0.03))
    assert float(displacement_loss(u, s2, target, a, m)) == pytest.approx(0.01 / (2 * 0.04), rel=1e-4)
    # Off by default; with a weight it adds to Eq. 14 (balanced or not).
    for balanced in (False, True):
        base = float(stage2_loss(u, s2, target, amp, valid, balanced=balanced))
        assert float(stage2_loss(u, s2, target, amp, valid, balanced=balanced, lambda_d=2.0)) == pytest.approx(
            base + 2 * 0.01 / (2 * 0.04), rel=1e-4)


def test_balanced_loss_weighs_a_few_moving_tokens_like_the_many_still_ones():
    # One moving token among nine still ones (an eye blink): the token mean of Eq. 14
    # barely charges for getting the moving token wrong; the balanced loss charges half.
    T = 10
    target = torch.zeros(1, T, 2)
    target[0, 0] = torch.tensor([0.0, 0.03])
    amp = torch.zeros(1, T)
    amp[0, 0] = 0.03
    valid = torch.ones(1, T, dtype=torch.bool)
    a = amp.clamp(min=AMPLITUDE_FLOOR)
    u, s = (target / a[..., None]).clamp(-1, 1), torch.log(a)
    assert float(stage2_loss(u, s, target, amp, valid, balanced=True)) == pytest.approx(0.0, abs=1e-7)
    wrong = s.clone()
    wrong[0, 0] = torch.log(torch.tensor(AMPLITUDE_FLOOR))  # the moving token predicted still
    gap = float(torch.log(torch.tensor(0.03 / AMPLITUDE_FLOOR)))
    assert float(stage2_loss(u, wrong, target, amp, valid)) == pytest.approx(gap / T, rel=1e-5)
    assert float(stage2_loss(u, wrong, target, amp, valid, balanced=True)) == pytest.approx(gap / 2, rel=1e-5)
    # A still token has no direction to learn: the balanced loss ignores its direction.
    u2 = u.clone()
    u2[0, 5] = torch.tensor([0.7, -0.7])
    assert float(stage2_loss(u2, s, target, amp, valid, balanced=True)) == pytest.approx(0.0, abs=1e-7)
    # Padding counts for nothing.
    valid[0, 5:] = False
    assert float(stage2_loss(u, wrong, target, amp, valid, balanced=True)) == pytest.approx(gap / 2, rel=1e-5)


def test_class_embedding_and_appearance_switches():
    torch.manual_seed(0)
    args = _inputs([3, 4])
    cls_a, cls_b = torch.tensor([[0, 5]]), torch.tensor([[0, 9]])
    with torch.no_grad():
        plain = KeyposeTransformer(TINY).eval()
        assert torch.equal(plain(*args, cls_a)[0], plain(*args, cls_b)[0])
        m = KeyposeTransformer(dataclasses.replace(TINY, class_dim=8)).eval()
        ua, ub = m(*args, cls_a)[0], m(*args, cls_b)[0]
        assert not torch.allclose(ua, ub)
        with pytest.raises(ValueError, match="layer_class"):
            m(*args)
        # Without the appearance term the features are not read at all.
        blind = KeyposeTransformer(dataclasses.replace(TINY, appearance_dim=None)).eval()
        other = list(args)
        other[4] = torch.randn_like(args[4])
        assert blind.w_a is None and torch.equal(blind(*args)[0], blind(*other)[0])


def test_checkpoint_round_trip_and_strict_loading(tmp_path):
    torch.manual_seed(0)
    cfg = dataclasses.replace(TINY, vocab_size=8)
    m = KeyposeTransformer(cfg).eval()
    save(tmp_path / "ck", m, list(VOCAB_8), "efficientnet-lite0", {"name": "ck"}, card="# card\n")
    ck = load(tmp_path / "ck")
    args = _inputs([3, 4])
    with torch.no_grad():
        torch.testing.assert_close(ck.model(*args)[0], m(*args)[0])
    assert ck.vocab == list(VOCAB_8) and (tmp_path / "ck" / "MODEL_CARD.md").is_file()
    with pytest.raises(UserError, match="already exists"):
        save(tmp_path / "ck", m, list(VOCAB_8), "efficientnet-lite0")

    from safetensors.torch import load_file, save_file

    w = tmp_path / "ck" / "model.safetensors"
    good = load_file(str(w))
    save_file({**good, "parallax.weight": torch.zeros(2)}, str(w))
    with pytest.raises(UserError, match="unused weights .'parallax.weight'"):
        load(tmp_path / "ck")
    save_file({k: v for k, v in good.items() if k != "f_mag.0.bias"}, str(w))
    with pytest.raises(UserError, match="missing weights .'f_mag.0.bias'"):
        load(tmp_path / "ck")
    bad = dict(good)
    bad["w_a.weight"] = torch.zeros(32, 9)
    save_file(bad, str(w))
    with pytest.raises(UserError, match=r"w_a.weight has shape \(32, 9\)"):
        load(tmp_path / "ck")
    with pytest.raises(UserError, match="not a Stage 2 checkpoint"):
        load(tmp_path)


def test_warm_start_copies_the_shared_rows_by_name(tmp_path):
    torch.manual_seed(0)
    small = KeyposeTransformer(dataclasses.replace(TINY, vocab_size=8))
    save(tmp_path / "s", small, list(VOCAB_8), "x")
    big = KeyposeTransformer(dataclasses.replace(TINY, vocab_size=24))
    shared = warm_start(big, list(VOCAB_24), load(tmp_path / "s"))
    assert shared == list(VOCAB_8)
    torch.testing.assert_close(big.e_par.weight[:8], small.e_par.weight)
    torch.testing.assert_close(big.blocks[0].qkv.weight, small.blocks[0].qkv.weight)


def test_ensemble_predicts_the_members_mean_and_round_trips(tmp_path):
    torch.manual_seed(0)
    cfg = dataclasses.replace(TINY, vocab_size=8)
    ens = KeyposeEnsemble(cfg, 3).eval()
    args = _inputs([3, 4])
    with torch.no_grad():
        u, s = ens(*args)
        mean = torch.stack([displacement(*m(*args)) for m in ens.members]).mean(0)
        assert u.abs().max() <= 1.0 + 1e-6
        torch.testing.assert_close(displacement(u, s), mean)
        assert not torch.allclose(displacement(*ens.members[0](*args)), mean)
    assert count_parameters(ens) == 3 * count_parameters(ens.members[0])
    save(tmp_path / "e", ens, list(VOCAB_8), "x")
    ck = load(tmp_path / "e")
    assert isinstance(ck.model, KeyposeEnsemble) and len(ck.model.members) == 3
    with torch.no_grad():
        torch.testing.assert_close(displacement(*ck.model(*args)), mean)
    with pytest.raises(UserError, match="warm-start from a single model"):
        warm_start(KeyposeTransformer(cfg), list(VOCAB_8), ck)
    # The record's member count must match the weights, like every other field.
    import json

    arch = tmp_path / "e" / "architecture.json"
    arch.write_text(json.dumps({**json.loads(arch.read_text()), "members": 2}))
    with pytest.raises(UserError, match="unused weights .'members.2"):
        load(tmp_path / "e")


def test_efficientnet_encoder_loads_and_caches(tmp_path):
    from bunraku.animate.appearance import FeatureCache, get_encoder, layer_tile

    enc = get_encoder()
    assert enc.dim == 1280
    tex = np.zeros((40, 60, 4), np.uint8)
    tex[10:30, 5:25] = (200, 50, 50, 255)
    tile = layer_tile(tex)
    assert tile.shape == (128, 128, 3)
    # The 20x20 content fills the tile (centred crop to the alpha box).
    assert tile[64, 64, 0] == pytest.approx(200 / 255, abs=1e-3)
    cache = FeatureCache(enc, tmp_path / "feats")
    other = tex.copy()
    other[10:30, 5:25] = (20, 200, 50, 255)
    f = cache.features([tex, other])
    assert f.shape == (2, 1280) and not np.allclose(f[0], f[1])
    assert len(list((tmp_path / "feats").glob("*.npy"))) == 2
    again = FeatureCache(enc, tmp_path / "feats").features([other])
    np.testing.assert_array_equal(again[0], f[1])


def test_group_position_tells_the_upper_lid_from_the_lower():
    from bunraku.animate.model import group_position
    from bunraku.rig.taxonomy import SUBCLASS_IDS

    lash_l, iris_l, lash_r, lips = (SUBCLASS_IDS.index(s) for s in
                                    ("eyes/lash_l", "eyes/iris_l", "eyes/lash_r", "mouth/lips"))
    # one character: an upper and a lower lash and an iris of the left eye, a right
    # eye's lash far away, and a padding token
    v = torch.tensor([[[0.30, -0.50], [0.40, -0.50],   # upper lash
                       [0.30, -0.30], [0.40, -0.30],   # lower lash
                       [0.35, -0.40],                  # iris
                       [-0.40, -0.45],                 # right lash
                       [9.0, 9.0]]])                   # padding
    cls = torch.tensor([[lash_l] * 4 + [iris_l, lash_r, 0]])
    valid = torch.tensor([[True] * 6 + [False]])
    rel = group_position(v, valid, cls)
    assert (rel[0, :2, 1] < -0.8).all() and (rel[0, 2:4, 1] > 0.8).all()
    assert abs(rel[0, 4, 1]) < 1e-6 and abs(rel[0, 4, 0]) < 1e-6  # the iris is the eye's centre
    assert torch.equal(rel[0, 6], torch.zeros(2))  # padding reads as 0
    assert torch.allclose(rel[0, 5], torch.zeros(2))  # alone in its group: its own centre
    # the same eye elsewhere on the canvas, at half the size, in a batch beside the first
    # (and with a mouth that is no part of the eye): the same places in the eye
    v2 = torch.cat([v[:, :6] * 0.5 + torch.tensor([0.2, 0.4]), torch.tensor([[[0.0, 0.5]]])], dim=1)
    cls2 = torch.tensor([[lash_l] * 4 + [iris_l, lash_r, lips]])
    both = group_position(torch.cat([v, v2]), torch.cat([valid, torch.ones(1, 7, dtype=torch.bool)]),
                          torch.cat([cls, cls2]))
    torch.testing.assert_close(both[0], rel[0])
    # about the same places (the box's padding is in frame units, so at half the size the
    # edges read a little nearer the centre)
    assert torch.equal(torch.sign(both[1, :4]), torch.sign(rel[0, :4]))
    torch.testing.assert_close(both[1, :5], rel[0, :5], atol=0.15, rtol=0)


def test_a_brow_is_no_part_of_its_eye():
    from bunraku.animate.model import group_position
    from bunraku.rig.taxonomy import SUBCLASS_IDS

    lash_l, brow_l = SUBCLASS_IDS.index("eyes/lash_l"), SUBCLASS_IDS.index("eyes/brow_l")
    eye = torch.tensor([[[0.30, -0.50], [0.30, -0.30]]])  # an upper and a lower lid
    valid = torch.ones(1, 3, dtype=torch.bool)
    for brow_y in (-0.70, -0.90):  # a brow drawn nearer the eye, or higher
        v = torch.cat([eye, torch.tensor([[[0.30, brow_y]]])], 1)
        rel = group_position(v, valid, torch.tensor([[lash_l, lash_l, brow_l]]))
        assert rel[0, 0, 1] < -0.8 and rel[0, 1, 1] > 0.8  # the lids fill their own eye box


def test_anchor_position_places_vertices_on_the_face_and_the_torso():
    from bunraku.animate.model import anchor_position
    from bunraku.rig.taxonomy import SUBCLASS_IDS

    skin, body, lash = (SUBCLASS_IDS.index(s) for s in ("face/skin", "torso/body", "eyes/lash_l"))
    # a face box x 0..0.4, y -0.6..-0.2, a torso box x -0.2..0.6, y 0..0.8, an eye on the
    # face, and a padding token
    v = torch.tensor([[[0.0, -0.6], [0.4, -0.2], [-0.2, 0.0], [0.6, 0.8], [0.2, -0.4], [9.0, 9.0]]])
    cls = torch.tensor([[skin, skin, body, body, lash, 0]])
    valid = torch.tensor([[True] * 5 + [False]])
    rel = anchor_position(v, valid, cls)
    assert rel.shape == (1, 6, 4)
    torch.testing.assert_close(rel[0, 4, :2], torch.zeros(2))  # the eye is the face's centre
    assert abs(rel[0, 4, 2]) < 1e-6 and rel[0, 4, 3] < -1.5  # straight above the torso, outside its box
    assert (rel[0, 0, :2] < -0.9).all() and (rel[0, 1, :2] > 0.9).all()  # the face's corners
    assert torch.equal(rel[0, 5], torch.zeros(4))  # padding reads as 0
    # the same character twice the size elsewhere: the same places (but for the box's
    # padding, which is in frame units)
    big = anchor_position(v * 2 - 0.5, valid, cls)
    torch.testing.assert_close(big[0, :5], rel[0, :5], atol=0.06, rtol=0.03)
    # a character with no face or torso layer is placed in the box of all its vertices
    lone = anchor_position(v[:, 4:], valid[:, 4:], cls[:, 4:])
    torch.testing.assert_close(lone[0, 0], torch.zeros(4))


def test_group_position_switch():
    args = _inputs([3, 4])
    cls = torch.tensor([[0, 5]])
    m = KeyposeTransformer(dataclasses.replace(TINY, group_freqs=2)).eval()
    with torch.no_grad():
        assert m(*args, cls)[0].shape == (1, 7, 2)
        with pytest.raises(ValueError, match="layer_class"):
            m(*args)
    assert KeyposeTransformer(TINY).cfg.group_freqs is None  # off unless asked for
    m = KeyposeTransformer(dataclasses.replace(TINY, anchor_freqs=1)).eval()
    with torch.no_grad():
        assert m(*args, cls)[0].shape == (1, 7, 2)
        with pytest.raises(ValueError, match="layer_class"):
            m(*args)
    assert KeyposeTransformer(TINY).cfg.anchor_freqs is None
