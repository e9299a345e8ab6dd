"""Stage 2 checkpoints: a directory with

- ``model.safetensors``: the trained weights (no optimiser state),
- ``vocab.json``: the parameter vocabulary, a list whose order is the embedding index,
- ``architecture.json``: ``{"model": ModelConfig fields, "encoder": spec, ...}``, with
  ``"members": K`` for an ensemble of K models of that config (``KeyposeEnsemble``);
  records written before optional inputs were ``None`` when off are read through
  ``upgrade_model_record``,
- ``prior.json``: the fitted motion prior, for a model that takes one
  (``ModelConfig.motion_prior``; ``bunraku.animate.prior``),
- ``MODEL_CARD.md``: per-parameter quality, training data and licence categories, and the
  command that reproduces it.

Loading is strict (the paper's App. "What We Tried" trap): every weight in the file must
be used by the model built from the architecture record, every model weight must be in
the file, and every shape must match; otherwise one ``UserError`` line, never a silently
crippled model.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from bunraku.animate.model import KeyposeEnsemble, KeyposeTransformer, ModelConfig
from bunraku.animate.prior import MotionPrior
from bunraku.errors import UserError
from bunraku.fsio import atomic_dir

WEIGHTS = "model.safetensors"
VOCAB = "vocab.json"
ARCH = "architecture.json"
CARD = "MODEL_CARD.md"
PRIOR = "prior.json"

#: The checkpoint committed with the package.
DEFAULT_DIR = Path(__file__).resolve().parent / "weights"


@dataclass
class Checkpoint:
    model: KeyposeTransformer | KeyposeEnsemble
    vocab: list[str]
    encoder: str
    record: dict  # the full architecture.json (model, encoder, training provenance)
    path: Path


def save(
    path: Path | str,
    model: KeyposeTransformer | KeyposeEnsemble,
    vocab: list[str],
    encoder: str,
    extra: dict | None = None,
    card: str | None = None,
    overwrite: bool = False,
    files: dict[str, bytes] | None = None,
) -> Path:
    """Write a checkpoint directory atomically (``bunraku.fsio``; with ``overwrite`` it
    replaces only a previous checkpoint). ``files``: more {name: bytes} to put in it
    (training logs)."""
    path = Path(path)
    if len(vocab) != model.cfg.vocab_size:
        raise ValueError(f"vocabulary has {len(vocab)} ids, model expects {model.cfg.vocab_size}")
    with atomic_dir(path, overwrite, kind="checkpoint") as tmp:
        tensors = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in model.state_dict().items()}
        save_file(tensors, str(tmp / WEIGHTS))
        (tmp / VOCAB).write_text(json.dumps(list(vocab), indent=1) + "\n")
        record = {"model": model.cfg.to_dict(), "encoder": encoder, **(extra or {})}
        if isinstance(model, KeyposeEnsemble):
            record["members"] = len(model.members)
        (tmp / ARCH).write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        if card is not None:
            (tmp / CARD).write_text(card)
        if model.cfg.motion_prior:
            if model.prior is None:
                raise ValueError("the model takes a motion prior but has none fitted")
            (tmp / PRIOR).write_text(model.prior.to_json())
        for name, data in (files or {}).items():
            (tmp / name).write_bytes(data)
    return path


#: Old spellings of "off" in an architecture record: field -> test on the stored value.
_OLD_OFF = {"class_dim": lambda v: v == 0, "group_freqs": lambda v: v < 0, "anchor_freqs": lambda v: v < 0}


def upgrade_model_record(model: dict) -> dict:
    """``model`` (an architecture record's ``"model"``) in the current spelling, where an
    optional input that is off is ``None``. Records written before (the shipped checkpoint
    among them) said off as ``class_dim`` 0, ``group_freqs`` / ``anchor_freqs`` -1 and
    ``appearance`` false beside a width; each maps to the same model, weight for weight. A
    record already in the current spelling comes back equal."""
    out = {k: None if k in _OLD_OFF and v is not None and _OLD_OFF[k](v) else v
           for k, v in model.items() if k != "appearance"}
    if not model.get("appearance", True):
        out["appearance_dim"] = None
    return out


def load(path: Path | str | None = None, device: str | torch.device = "cpu") -> Checkpoint:
    """Load and strictly verify a checkpoint directory (default: the shipped one)."""
    path = Path(path) if path else DEFAULT_DIR
    for name in (WEIGHTS, VOCAB, ARCH):
        if not (path / name).is_file():
            raise UserError(f"{path}: not a Stage 2 checkpoint ({name} is missing)")
    try:
        record = json.loads((path / ARCH).read_text())
        vocab = json.loads((path / VOCAB).read_text())
        cfg = ModelConfig.from_dict(upgrade_model_record(record["model"]))
        members = int(record.get("members", 1))
    except (ValueError, KeyError, TypeError) as e:
        raise UserError(f"{path / ARCH}: unreadable architecture record ({e})") from None
    if not isinstance(vocab, list) or len(vocab) != cfg.vocab_size:
        raise UserError(f"{path / VOCAB}: {len(vocab)} parameter ids but the model has {cfg.vocab_size} rows")
    try:
        tensors = load_file(str(path / WEIGHTS))
    except (SafetensorError, OSError) as e:
        raise UserError(f"{path / WEIGHTS}: unreadable weights ({e})") from None
    if members < 1:
        raise UserError(f"{path / ARCH}: members is {members}, not a positive count")
    model = KeyposeTransformer(cfg) if members == 1 else KeyposeEnsemble(cfg, members)
    expected = model.state_dict()
    unused = sorted(set(tensors) - set(expected))
    missing = sorted(set(expected) - set(tensors))
    if unused or missing:
        raise UserError(
            f"{path / WEIGHTS}: does not match its architecture record "
            f"(unused weights {unused[:3]}{'...' if len(unused) > 3 else ''}, "
            f"missing weights {missing[:3]}{'...' if len(missing) > 3 else ''})"
        )
    bad = [k for k in expected if tuple(expected[k].shape) != tuple(tensors[k].shape)]
    if bad:
        k = bad[0]
        raise UserError(
            f"{path / WEIGHTS}: weight {k} has shape {tuple(tensors[k].shape)}, "
            f"the architecture record needs {tuple(expected[k].shape)} ({len(bad)} mismatched)"
        )
    model.load_state_dict(tensors, strict=True)
    has_prior = (path / PRIOR).is_file()
    if cfg.motion_prior != has_prior:
        raise UserError(f"{path}: the architecture record {'needs' if cfg.motion_prior else 'has no use for'} "
                        f"{PRIOR}, which is {'missing' if cfg.motion_prior else 'present'}")
    if has_prior:
        try:
            model.prior = MotionPrior.from_json((path / PRIOR).read_text())
        except (ValueError, KeyError, TypeError) as e:
            raise UserError(f"{path / PRIOR}: unreadable motion prior ({e})") from None
    model.to(device).eval()
    return Checkpoint(model, [str(v) for v in vocab], str(record.get("encoder", "")), record, path)


def warm_start(model: KeyposeTransformer, vocab: list[str], source: Checkpoint) -> list[str]:
    """Copy every weight of ``source`` into ``model`` where the shapes agree, and the
    parameter-embedding rows by parameter *name* (the 24-parameter model warm-starts the
    8 shared rows). Returns the names whose rows were copied."""
    if isinstance(source.model, KeyposeEnsemble):
        raise UserError(f"{source.path}: an ensemble of {len(source.model.members)} models; "
                        "warm-start from a single model")
    src = source.model.state_dict()
    dst = model.state_dict()
    for k, v in src.items():
        if k != "e_par.weight" and k in dst and dst[k].shape == v.shape:
            dst[k] = v.clone()
    shared = [p for p in vocab if p in source.vocab]
    for p in shared:
        dst["e_par.weight"][vocab.index(p)] = src["e_par.weight"][source.vocab.index(p)]
    model.load_state_dict(dst, strict=True)
    return shared
