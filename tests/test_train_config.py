"""Each Stage 2 setting once: ``bunraku train`` / ``eval`` options built from the
ModelConfig / TrainConfig / Recipe fields, optional inputs ``None`` when off (old records
mapped, the shipped checkpoint predicting bit for bit as before), the named configs
``paper`` / ``shipped`` with ``--set``, and the model card beside the training code."""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bunraku.animate.checkpoint import DEFAULT_DIR, load, upgrade_model_record
from bunraku.animate.model import KeyposeTransformer, ModelConfig
from bunraku.cli import build_parser, main
from bunraku.train import configs as C
from bunraku.train.loop import TrainConfig

EXAMPLE = "bunraku/example/data/example.bunraku"

#: sha256 of the offsets (tracks by parameter, then layer) that `bunraku animate` predicts
#: for the example bundle with the shipped checkpoint, measured with the code before
#: optional inputs were None when off.
SHIPPED_OFFSETS_SHA256 = "dfe4c27db2eac114396533dd9bab56a52e5db0138f71995f53fe2db9bf548ded"

#: Tiny runs on the example's pack and sha256 of their model.safetensors, measured with
#: the code before the options were built from the fields (old flag spellings).
TINY = ["--d-model", "32", "--blocks", "1", "--epochs", "1", "--max-vertices", "8", "--max-tokens", "200",
        "--threads", "1"]
TINY_RUNS = {
    "plain": ([], "238bada0d4f36e2af2ddd929178dc913f0830b0718163d3659d555f75c26b55d"),
    "every switch": (["--class-dim", "4", "--group-freqs", "1", "--anchor-freqs", "0", "--motion-prior",
                      "--no-appearance", "--balanced-loss"],
                     "dec172c4b4d615deb12a8ae5201ff2535ff6c4c16236e83b3f421a20e1f8f6cc"),
}
#: The same two runs spelled as the named config and --set items.
TINY_SETS = ["d_model=32", "n_blocks=1", "epochs=1", "max_vertices=8", "max_tokens=200", "threads=1"]
SWITCH_SETS = ["class_dim=4", "group_freqs=1", "anchor_freqs=0", "motion_prior=true", "appearance_dim=none",
               "balanced=true"]


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _one_line_error(capsys, says: str) -> None:
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bunraku: error: ") and says in lines[0], cap.err
    assert "Traceback" not in cap.err and not cap.out


@pytest.fixture(scope="module")
def pack(tmp_path_factory):
    out = tmp_path_factory.mktemp("pack") / "pack"
    assert main(["corpus", "pack", EXAMPLE, "-o", str(out)]) == 0
    return out


def _recipe(argv: list[str]):
    """The recipe the CLI resolves for ``bunraku train ARGV`` (parsing only)."""
    from bunraku.cli.train import recipe_from_args

    return recipe_from_args(build_parser().parse_args(["train", "--pack", "P", "-o", "O", *argv]))


# -- None when off, and old records ----------------------------------------------------

def test_shipped_checkpoint_predicts_bit_for_bit_as_before(tmp_path):
    out = tmp_path / "a.bunraku"
    # the checkpoint's own field: the blink as the model predicts it, no hair sway added,
    # only the parameters it predicts (not the gaze, brows and breath built from classes)
    assert main(["animate", EXAMPLE, "-o", str(out), "--blink", "model", "--no-sway"]) == 0
    from bunraku.rig.bundle import load as load_bundle

    vocab = set(load().vocab)
    h = hashlib.sha256()
    for t in sorted((t for t in load_bundle(out).tracks if t.parameter in vocab), key=lambda t: (t.parameter, t.layer)):
        h.update(np.ascontiguousarray(t.offsets).tobytes())
    assert h.hexdigest() == SHIPPED_OFFSETS_SHA256
    # The shipped record says "off" the old way; it loads in the one current spelling.
    cfg = load().model.cfg
    assert (cfg.appearance_dim, cfg.appearance, cfg.class_dim, cfg.group_freqs) == (None, False, 16, 3)


def test_old_off_spellings_map_to_none_and_are_refused_when_built():
    old = {**ModelConfig(d_model=32, n_blocks=1, appearance_dim=8).to_dict(), "class_dim": 0,
           "group_freqs": -1, "anchor_freqs": -1, "appearance": False}
    new = upgrade_model_record(old)
    assert "appearance" not in new
    assert (new["class_dim"], new["group_freqs"], new["anchor_freqs"], new["appearance_dim"]) == (None,) * 4
    assert upgrade_model_record({**old, "appearance": True})["appearance_dim"] == 8
    cur = ModelConfig(class_dim=4, group_freqs=0).to_dict()
    assert upgrade_model_record(cur) == cur  # the current spelling comes back equal
    off = ModelConfig()
    assert (off.class_dim, off.group_freqs, off.anchor_freqs, off.motion_prior) == (None, None, None, False)
    for bad in ({"class_dim": 0}, {"group_freqs": -1}, {"anchor_freqs": -1}, {"appearance_dim": 0}):
        with pytest.raises(ValueError, match="or None for off"):
            ModelConfig(**bad)
    # Off builds the same weights as before: no e_cls, no W_a, the paper's token width.
    m = KeyposeTransformer(ModelConfig.from_dict(new))
    assert m.e_cls is None and m.w_a is None and m.w_v.in_features == 26 + 64 + 7 + 64


def test_an_old_record_on_disk_loads_to_the_same_model(tmp_path):
    ck = tmp_path / "ck"
    ck.mkdir()
    for p in DEFAULT_DIR.iterdir():
        (ck / p.name).write_bytes(p.read_bytes())
    rec = json.loads((ck / "architecture.json").read_text())
    assert rec["model"]["appearance"] is False  # the shipped record is in the old spelling
    rec["model"] = ModelConfig.from_dict(upgrade_model_record(rec["model"])).to_dict()
    (ck / "architecture.json").write_text(json.dumps(rec))
    a, b = load(), load(ck)
    assert a.model.cfg == b.model.cfg
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert sa.keys() == sb.keys() and all(np.array_equal(sa[k].numpy(), sb[k].numpy()) for k in sa)


# -- options from the fields -----------------------------------------------------------

def test_every_field_is_an_option_with_its_fields_help(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "2000")  # one help line per option
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    lines = capsys.readouterr().out.splitlines()
    for name, (_, f, _) in C.settings().items():
        if name in ("vocab_size", "appearance_dim", "per_layer"):  # follow --vocab, the packs, --variant
            continue
        flag = f"--{name.replace('_', '-')}"
        at = [i for i, line in enumerate(lines) if line.strip().startswith(flag)]
        assert at and f.metadata["help"] in " ".join(lines[at[0]:at[0] + 2]), name
    text = "\n".join(lines)
    for old in ("--blocks", "--heads", "--balanced-loss", "--no-appearance", "--config", "--set"):
        assert old in text


def test_old_flags_and_config_with_set_train_the_weights_they_trained_before(tmp_path, pack, capsys):
    for label, (extra, sha) in TINY_RUNS.items():
        old, new = tmp_path / f"old-{len(extra)}", tmp_path / f"new-{len(extra)}"
        assert main(["train", "--pack", str(pack), "-o", str(old), *TINY, *extra]) == 0
        sets = TINY_SETS + (SWITCH_SETS if extra else [])
        assert main(["train", "--pack", str(pack), "-o", str(new), "--config", "paper", "--set", *sets]) == 0
        assert _sha(old / "model.safetensors") == _sha(new / "model.safetensors") == sha, label
        # The card says how to train it again, as the named config and its --set items.
        command = (new / "MODEL_CARD.md").read_text().split("```\n")[-2].strip()
        assert command.startswith(f"bunraku train --pack {pack} -o {new} --config paper --set ")
        words = shlex.split(command)[2:]
        i = words.index("-o")
        assert _recipe(words[i + 2:]) == _recipe(TINY + extra)
    capsys.readouterr()


def test_flags_then_set_override_the_named_config():
    assert _recipe([]) == C.CONFIGS["paper"]
    r = _recipe(["--config", "shipped", "--d-model", "32", "--set", "d_model=16", "lr=5e-4", "--no-balanced",
                 "--set", "group_freqs=none", "members=2"])
    assert (r.model.d_model, r.train.lr, r.train.balanced, r.model.group_freqs, r.members) == (16, 5e-4, False,
                                                                                                None, 2)
    assert r.model.class_dim == 16 and r.train.epochs == 24  # the rest stays the config's
    assert _recipe(["--variant", "coord-mlp"]).model.n_blocks == 0


# -- named configs ---------------------------------------------------------------------

def test_config_shipped_is_the_shipped_checkpoints_config():
    ck = load()
    r = _recipe(["--config", "shipped"])
    assert C.model_for_data(r, 1280) == ck.model.cfg
    assert C.model_for_data(r, 1280) == ModelConfig.from_dict(upgrade_model_record(ck.record["model"]))
    training = ck.record["training"]
    assert r.train == TrainConfig(**training["train_config"])
    assert r.members == ck.record["members"] == len(ck.model.members)
    assert list(range(r.train.seed, r.train.seed + r.members)) == training["seeds"]
    assert C.vocabulary(r.vocab) == ck.vocab
    # The paper config is the code's defaults.
    assert C.CONFIGS["paper"] == C.Recipe(ModelConfig(), TrainConfig(), 1, "8")


def test_shipped_model_card_reproduces_it_by_name():
    card = (DEFAULT_DIR / "MODEL_CARD.md").read_text()
    command = card.split("## Reproduce")[1].split("```")[1].strip()
    name = json.loads((DEFAULT_DIR / "architecture.json").read_text())["name"]
    assert command == C.reproduce_command("shipped", C.CONFIGS["shipped"], ["pack-artist", "pack-gen"],
                                          "bunraku/animate/weights", name=name, force=True)
    assert command.split(" --name ")[0] == "bunraku train --pack pack-artist pack-gen -o bunraku/animate/weights"
    assert "--set" not in command


def test_model_card_lives_with_the_training_code_and_reads_old_records():
    from bunraku.train.card import model_card

    record = json.loads((DEFAULT_DIR / "architecture.json").read_text())
    card = model_card(record["name"], record, [], None, "CMD")
    shipped = (DEFAULT_DIR / "MODEL_CARD.md").read_text()
    arch = card.split("## Architecture")[1].split("## Training data")[0]
    assert arch == shipped.split("## Architecture")[1].split("## Training data")[0]
    # The runtime never imports the training-side modules (the card among them).
    training_side = {f"bunraku.train.{m}" for m in ("card", "configs", "commands", "loop")}
    for path in Path("bunraku/animate").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [node.module] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
                assert not training_side & set(names), path


def test_help_of_the_cli_does_not_import_torch():
    code = ("import sys; from bunraku.cli import build_parser; build_parser(); "
            "print('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "False"


# -- one-line errors -------------------------------------------------------------------

@pytest.mark.parametrize("argv, says", [
    (["--set", "lrr=5e-4"], "--set lrr=5e-4: no setting 'lrr' in ModelConfig, TrainConfig or the recipe; did you mean lr?"),
    (["--set", "lr=fast"], "--set lr=fast: 'fast' is not a float"),
    (["--set", "epochs=2.5"], "--set epochs=2.5: '2.5' is not an int"),
    (["--set", "motion_prior=maybe"], "--set motion_prior=maybe: 'maybe' is not true or false"),
    (["--set", "lr"], "--set lr: give FIELD=VALUE"),
    (["--set", "class_dim=0"], "--set class_dim=0: class_dim is 0: at least 1, or None for off"),
    (["--set", "vocab_size=24"], "--set vocab_size=24: vocab_size follows the vocabulary"),
    (["--set", "members=0"], "--set members=0: members is 0: needs at least 1"),
    (["--set", "vocab=12"], "--set vocab=12: vocab is '12': one of 8, 24"),
    (["--class-dim", "0"], "--class-dim 0: class_dim is 0: at least 1, or None for off"),
    (["--group-freqs", "-1"], "--group-freqs -1: group_freqs is -1: at least 0, or None for off"),
    (["--members", "0"], "--members 0: members is 0: needs at least 1"),
])
def test_bad_settings_are_one_line_errors_before_any_work(tmp_path, pack, capsys, argv, says):
    out = tmp_path / "ck"
    assert main(["train", "--pack", str(pack), "-o", str(out), "--config", "shipped", *argv]) == 2
    _one_line_error(capsys, says)
    assert not out.exists() and not out.with_name("ck.work").exists()


def test_eval_takes_the_same_settings(capsys):
    assert main(["eval", "--checkpoint", str(DEFAULT_DIR), EXAMPLE, "--set", "bf16=perhaps"]) == 2
    _one_line_error(capsys, "--set bf16=perhaps: 'perhaps' is not true or false")
    args = build_parser().parse_args(["eval", "--cv", "3", "--pack", "P", "--config", "shipped", "--members", "1"])
    from bunraku.cli.train import recipe_from_args

    assert recipe_from_args(args) == dataclasses.replace(C.CONFIGS["shipped"], members=1)
