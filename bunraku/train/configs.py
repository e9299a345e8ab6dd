"""Named Stage 2 training configurations: a config, then overrides (the nanoGPT pattern),
``bunraku train --config paper|shipped [--set FIELD=VALUE ...]``.

A ``Recipe`` is everything a run needs besides its data: the architecture
(``ModelConfig``), the training run (``TrainConfig``), the ensemble size and the
vocabulary. Every setting lives once, as a field of one of those three dataclasses, with
its help in the field's metadata; ``--set`` and the training CLI's options are built from
the fields. Two model fields follow the data: ``vocab_size`` is the vocabulary's length
(set ``vocab`` instead), and ``appearance_dim`` is the packs' encoder width whatever
number is set, or ``None`` for no appearance term."""

from __future__ import annotations

import dataclasses
import difflib
import shlex
import typing
from dataclasses import dataclass, field

from bunraku.animate.model import ModelConfig, config_field
from bunraku.errors import UserError
from bunraku.train.loop import TrainConfig

#: Vocabulary name -> the ``bunraku.rig.parameters`` list it names.
VOCABS = {"8": "VOCAB_8", "24": "VOCAB_24"}

#: The model field that only follows the data, and what sets it (for the error message).
DERIVED = {"vocab_size": "follows the vocabulary (--set vocab=8|24)"}


@dataclass(frozen=True)
class Recipe:
    """A complete training configuration. ``members`` models are trained alike from seeds
    ``train.seed``, ``train.seed + 1``, ... and averaged (``train_ensemble``)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    members: int = config_field(1, "train K models alike from seeds seed..seed+K-1 and average their Δv "
                                "(an ensemble)")
    vocab: str = config_field("8", "parameter vocabulary (8 or 24 parameter ids)")

    def __post_init__(self):
        if self.members < 1:
            raise ValueError(f"members is {self.members}: needs at least 1")
        if self.vocab not in VOCABS:
            raise ValueError(f"vocab is {self.vocab!r}: one of {', '.join(VOCABS)}")


#: The named configs. ``paper``: the paper's joint transformer recipe, the code's
#: defaults. ``shipped``: exactly the run recorded in the shipped checkpoint
#: (``bunraku/animate/weights/architecture.json``): an ensemble of 4 coordinate MLPs
#: (d=64, no attention blocks) with the subclass embedding, the motion prior, the
#: part-group and anchor positions and the balanced loss, no appearance term.
CONFIGS = {
    "paper": Recipe(),
    "shipped": Recipe(
        model=ModelConfig(d_model=64, n_blocks=0, appearance_dim=None, class_dim=16, motion_prior=True,
                          group_freqs=3, anchor_freqs=3),
        train=TrainConfig(epochs=24, lr=1e-3, max_vertices=12, max_tokens=400, balanced=True, threads=1),
        members=4,
    ),
}


def vocabulary(name: str) -> list[str]:
    """The parameter ids of vocabulary ``name`` (a key of ``VOCABS``), in embedding order."""
    import bunraku.rig.parameters as P

    return list(getattr(P, VOCABS[name]))


def settings() -> dict[str, tuple[str, dataclasses.Field, object]]:
    """Every setting by name: (where it lives, "model", "train" or "" for the recipe
    itself; its field; its resolved type). Names are unique across the three."""
    out = {}
    for part, cls in (("model", ModelConfig), ("train", TrainConfig), ("", Recipe)):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name not in ("model", "train"):
                out[f.name] = (part, f, hints[f.name])
    return out


def convert(hint, text: str):
    """``text`` as a value of type ``hint`` (int, float, bool, str, or one of those or
    None); raises ValueError naming what was expected. ``none`` is None where allowed;
    bools read true/false (also yes/no, on/off, 1/0)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    base = args[0] if args else hint
    low = text.strip().lower()
    if len(args) < len(typing.get_args(hint)) and low == "none":
        return None
    if base is bool:
        if low in ("true", "yes", "on", "1"):
            return True
        if low in ("false", "no", "off", "0"):
            return False
        raise ValueError(f"{text!r} is not true or false")
    try:
        return base(text)
    except ValueError:
        none = " or none" if len(args) < len(typing.get_args(hint)) else ""
        raise ValueError(f"{text!r} is not {'an' if base is int else 'a'} {base.__name__}{none}") from None


def parse_sets(items: list[str]) -> dict:
    """``--set FIELD=VALUE`` items as {field: value}; a UserError line for an item
    without ``=``, an unknown field (with the nearest names) or a value of the wrong type."""
    known = settings()
    out = {}
    for item in items:
        name, eq, text = item.partition("=")
        name = name.strip()
        if not eq:
            raise UserError(f"--set {item}: give FIELD=VALUE")
        if name not in known:
            near = difflib.get_close_matches(name, known, n=3)
            hint = f"; did you mean {' or '.join(near)}?" if near else " (see bunraku train --help)"
            raise UserError(f"--set {item}: no setting {name!r} in ModelConfig, TrainConfig or the recipe{hint}")
        try:
            value = convert(known[name][2], text)
        except ValueError as e:
            raise UserError(f"--set {item}: {e}") from None
        if name in DERIVED:
            raise UserError(f"--set {item}: {name} {DERIVED[name]}")
        out[name] = value
    return out


def override(recipe: Recipe, values: dict, origin: str) -> Recipe:
    """``recipe`` with the settings ``values`` ({field: value}, names of ``settings()``)
    replaced; a UserError line starting with ``origin`` (the option that asked) for a
    value the configs refuse, e.g. ``class_dim=0`` (off is none)."""
    known = settings()
    parts = {"model": {}, "train": {}, "": {}}
    for name, value in values.items():
        parts[known[name][0]][name] = value
    try:
        return dataclasses.replace(recipe, model=dataclasses.replace(recipe.model, **parts["model"]),
                                   train=dataclasses.replace(recipe.train, **parts["train"]), **parts[""])
    except ValueError as e:
        raise UserError(f"{origin}: {e}") from None


def build(config: str, options: dict | None = None, sets: list[str] | None = None) -> Recipe:
    """The named ``config``, then ``options`` ({field: value}, from the CLI's field
    flags), then the ``--set`` items, each applied in turn (a later one wins)."""
    recipe = CONFIGS[config]
    for name, value in (options or {}).items():
        recipe = override(recipe, {name: value}, f"--{name.replace('_', '-')} {format_value(value)}")
    for item in sets or []:
        recipe = override(recipe, parse_sets([item]), f"--set {item}")
    return recipe


def model_for_data(recipe: Recipe, feature_dim: int) -> ModelConfig:
    """The recipe's architecture with the fields that follow the data filled in: the
    vocabulary's length and, unless the appearance term is off, the packs' encoder width."""
    return dataclasses.replace(recipe.model, vocab_size=len(vocabulary(recipe.vocab)),
                               appearance_dim=None if recipe.model.appearance_dim is None else feature_dim)


def format_value(v) -> str:
    """A setting's value as ``--set`` reads it back (``convert(hint, format_value(v)) == v``)."""
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def differences(base: Recipe, recipe: Recipe) -> list[str]:
    """``FIELD=VALUE`` items that turn ``base`` into ``recipe`` (fields in declaration
    order). The fields that follow the data differ only in what they say: ``vocab_size``
    never, ``appearance_dim`` only in whether it is ``None``."""
    out = []
    for name, (part, _, _) in settings().items():
        a, b = (getattr(getattr(r, part) if part else r, name) for r in (base, recipe))
        if name in DERIVED or (name == "appearance_dim" and (a is None) == (b is None)):
            continue
        if a != b:
            out.append(f"{name}={format_value(b)}")
    return out


def reproduce_command(config: str, recipe: Recipe, packs: list[str], output: str, *, name: str | None = None,
                      exclude: list[str] | None = None, warm_start: str | None = None, force: bool = False) -> str:
    """The ``bunraku train`` line that trains ``recipe`` again: the named ``config`` and
    the ``--set`` items that differ from it, whatever spelling the run was given in."""
    sets = differences(CONFIGS[config], recipe)
    words = ["bunraku", "train", "--pack", *packs, "-o", output, *(["--name", name] if name else []),
             "--config", config, *(["--set", *sets] if sets else []), *(["--exclude", *exclude] if exclude else []),
             *(["--warm-start", warm_start] if warm_start else []), *(["--force"] if force else [])]
    return " ".join(shlex.quote(w) for w in words)
