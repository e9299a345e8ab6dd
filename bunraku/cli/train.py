"""``bunraku train`` (a Stage 2 checkpoint from packs) and ``bunraku eval`` (the paper's
protocol on bundles, or character-level k-fold CV on packs).

Their model and training options are built from the fields of ``ModelConfig``,
``TrainConfig`` and ``bunraku.train.configs.Recipe`` (flag ``--field-name``, the field's
help and type): a named ``--config``, then those options, then ``--set FIELD=VALUE``."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
from pathlib import Path

from bunraku.errors import UserError

#: Older spellings of field flags, kept because the docs and the shipped model card use them.
ALIASES = {"n_blocks": ("--blocks",), "n_heads": ("--heads",), "balanced": ("--balanced-loss",)}
#: Settings with no flag of their own (``--set`` still takes them): ``vocab_size``
#: follows ``--vocab``, ``appearance_dim`` the packs (``--no-appearance`` turns it off),
#: ``per_layer`` is ``--variant per-layer``.
NO_FLAG = ("vocab_size", "appearance_dim", "per_layer")
METAVARS = {"members": "K", "group_freqs": "M", "anchor_freqs": "M"}


def recipe_from_args(args):
    """The run's ``Recipe``: ``--config``, then the field options given, then ``--set``,
    then ``--variant`` (train only); a UserError line naming the option that a config
    refuses."""
    from bunraku.train import baselines as B
    from bunraku.train import configs as C

    recipe = C.build(args.config, {name: getattr(args, name) for name in C.settings() if hasattr(args, name)},
                     args.set)
    variant = getattr(args, "variant", "joint")
    if variant == "per-layer":
        recipe = dataclasses.replace(recipe, model=B.per_layer_config(recipe.model))
    elif variant == "coord-mlp":
        recipe = dataclasses.replace(recipe, model=B.coordinate_mlp_config(recipe.model))
    return recipe


def _train(args) -> int:
    from bunraku.animate.checkpoint import load as load_ckpt
    from bunraku.animate.checkpoint import save, warm_start
    from bunraku.animate.model import KeyposeTransformer, count_parameters
    from bunraku.train import configs as C
    from bunraku.train.card import model_card
    from bunraku.train.loop import support, train_ensemble
    from bunraku.train.pack import load_packs

    out = Path(args.output)
    recipe = recipe_from_args(args)
    if out.exists() and not args.force and not args.resume:
        raise UserError(f"{out}: already exists (pass --force to replace it, or --resume)")
    # read before training, so a bad file costs a line, not a training run
    results = _card_results(args.card_results) if args.card_results else None
    chars, manifests = load_packs(args.pack)
    if args.exclude:
        missing = sorted(set(args.exclude) - {c.group for c in chars})
        if missing:
            raise UserError(f"--exclude: no character of group {', '.join(missing)} in the packs")
        chars = [c for c in chars if c.group not in args.exclude]
        if not chars:
            raise UserError("--exclude: it leaves no character to train on")
    vocab = C.vocabulary(recipe.vocab)
    cfg = C.model_for_data(recipe, manifests[0]["feature_dim"])
    init = None
    if args.warm_start:
        src = load_ckpt(args.warm_start)
        init = KeyposeTransformer(cfg)
        shared = warm_start(init, vocab, src)
        print(f"warm start from {args.warm_start}: {len(shared)} parameter rows by name")
    work = out.with_name(out.name + ".work")
    model, info = train_ensemble(chars, vocab, cfg, recipe.train, recipe.members, out_dir=work,
                                 resume=args.resume, init=init)
    record_extra = {"name": args.name or out.name, "parameters": count_parameters(model), "training": info,
                    "support": support(chars, vocab), "packs": [m.get("mesh") for m in manifests],
                    "excluded_groups": sorted(args.exclude or [])}
    command = C.reproduce_command(args.config, recipe, args.pack, args.output, name=args.name,
                                  exclude=args.exclude, warm_start=args.warm_start, force=args.force)
    record = {"model": cfg.to_dict(), "encoder": manifests[0]["encoder"], **record_extra}
    card = model_card(args.name or out.name, record, manifests, results, command)
    logs = ({"train_log.csv": work / "train_log.csv"} if recipe.members == 1 else
            {f"train_log_member{k}.csv": work / f"member{k}" / "train_log.csv" for k in range(recipe.members)})
    save(out, model, vocab, manifests[0]["encoder"], record_extra, card, overwrite=True,
         files={name: log.read_bytes() for name, log in logs.items()})
    print(f"wrote {out} ({info['steps']} steps, {info['seconds']} s, final loss {info['final_loss']:.4f})")
    return 0


def _print_summary(title: str, s: dict) -> None:
    print(f"{title}: {s['characters']} characters, cos mean {s['cos_mean']:.3f} median {s['cos_median']:.3f}, "
          f"area-weighted mean {s['cos_area_mean']:.3f} median {s['cos_area_median']:.3f}, "
          f"magnitude ratio median {s['mag_median']:.3f}, {s['usable']} characters >= 0.80")
    for p, v in s["per_param"].items():
        print(f"  {p:18s} cos {v['cos']:.3f}  area {v['cos_area']:.3f}  mag {v['mag_median']:.3f}  "
              f"chars {v['characters']}  support {v['support']}")


def _eval(args) -> int:
    from bunraku.bench.pixels import format_pixel_table
    from bunraku.bench.stage2 import ModelPredictor, evaluate, format_table, summarise
    from bunraku.train import configs as C
    from bunraku.train.eval import cross_validate
    from bunraku.train.pack import load_packs

    recipe = recipe_from_args(args)
    if args.sheets and (args.no_pixels or not args.bundles):
        raise UserError("--sheets: needs the pixel score (BUNDLES, and no --no-pixels)")
    if args.cv:
        if not args.pack:
            raise UserError("--cv: needs --pack PACK...")
        chars, manifests = load_packs(args.pack)
        vocab = C.vocabulary(recipe.vocab)
        base = C.model_for_data(recipe, manifests[0]["feature_dim"])
        from bunraku.train import baselines as B

        cfgs = {"joint": base}
        if not args.joint_only:
            cfgs["per-layer (block-diagonal)"] = B.per_layer_config(base)
            cfgs["coordinate MLP"] = B.coordinate_mlp_config(base)
        rigs = None
        if args.bundles and not args.no_pixels:
            from bunraku.train.pack import rigs_for_characters

            rigs = rigs_for_characters(args.bundles, chars)
            if not rigs:
                raise UserError("--cv BUNDLES: no bundle holds a character of the packs (with the same vertices)")
        with _sheets(args) as on_sheet:
            res = cross_validate(chars, vocab, cfgs, recipe.train, k=args.cv, seed=recipe.train.seed,
                                 params=args.params, members=recipe.members, rigs=rigs, on_sheet=on_sheet)
        res["model_row"] = "joint"
        if args.json:
            print(json.dumps(res, indent=1))
        else:
            print(format_table(list(res["methods"].items())))
            if "pixels" in res:
                print(_pixel_title(len(rigs)))
                print(format_pixel_table(list(res["pixels"].items())))
        return 0
    if not args.checkpoint or not args.bundles:
        raise UserError("bunraku eval: give --checkpoint DIR and BUNDLES (or --cv K --pack PACK...)")
    from bunraku.animate.checkpoint import load as load_ckpt

    ckpt = load_ckpt(args.checkpoint)
    from bunraku.train.pack import characters_from_bundles

    chars, rigs = characters_from_bundles(args.bundles, ckpt.encoder)
    data_params = sorted({r.param for c in chars for r in c.records})
    unmapped = [p for p in data_params if p not in ckpt.vocab]
    model = ModelPredictor(ckpt.model, ckpt.vocab, recipe.train.bf16)
    triples = evaluate(model, chars, args.params, args.layers)
    s = summarise(triples, ckpt.record.get("support"))
    s["unmapped_parameters"] = unmapped
    if not args.no_pixels:
        from bunraku.bench.pixels import evaluate_pixels, summarise_pixels

        with _sheets(args) as on_sheet:
            keys = evaluate_pixels({"model": model}, chars, rigs, args.params, on_sheet=on_sheet,
                                   sheet_method="model")
        s["pixels"] = summarise_pixels(keys["model"])
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        _print_summary(str(ckpt.path), s)
        if unmapped:
            print(f"not in the checkpoint's vocabulary (not scored): {', '.join(unmapped)}")
        if "pixels" in s:
            print(_pixel_title(s["pixels"]["characters"]))
            print(format_pixel_table([(str(ckpt.path), s["pixels"])]))
    return 0


@contextlib.contextmanager
def _sheets(args):
    """``--sheets DIR``: yields the ``on_sheet`` callback that writes one PNG a
    character into a folder that appears whole at the end (None without the option)."""
    if not args.sheets:
        yield None
        return
    from bunraku.fsio import atomic_dir
    from bunraku.render.video import write_png

    with atomic_dir(args.sheets, args.force, kind="sheets") as tmp:
        yield lambda name, image: write_png(image, tmp / f"{name}.png")
    print(f"wrote {args.sheets}", file=sys.stderr)


def _pixel_title(characters: int) -> str:
    from bunraku.bench import pixels as P

    return (f"\nartist's pixel change reproduced per key (bunraku.bench.pixels; {characters} characters, "
            f"{P.SIZE} px over RGB {P.BACKGROUND}; 1 = the artist's frame, 0 = standing still):")


class _ConfigOptionsParser(argparse.ArgumentParser):
    """A subcommand parser that adds the config options (``_config_options``) when it
    first parses: they are built from ModelConfig and TrainConfig, whose modules import
    torch, which ``bunraku --help`` and every other command should not pay for."""

    def parse_known_args(self, args=None, namespace=None):
        if not getattr(self, "_config_options_added", False):
            self._config_options_added = True
            _config_options(self)
        return super().parse_known_args(args, namespace)


def _config_parser(sub, name: str, **kw) -> argparse.ArgumentParser:
    p = sub.add_parser(name, **kw)
    p.__class__ = _ConfigOptionsParser  # the same parser, with its config options added on first use
    return p


def _typed(hint):
    """An argparse ``type`` converting with ``configs.convert`` (its message on a bad value)."""
    from bunraku.train.configs import convert

    def parse(text: str):
        try:
            return convert(hint, text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    return parse


def _config_options(p) -> None:
    """``--config``, ``--set`` and one option per setting of ``configs.settings()`` (the
    field name as the flag, the field's help, its type; bools take ``--no-...``); an
    option given overrides the config's value, one not given leaves it."""
    from bunraku.train.configs import CONFIGS, VOCABS, format_value, settings

    g = p.add_argument_group("configuration", "a named config, then the options below, then --set "
                             "(help shows the paper config's values)")
    g.add_argument("--config", choices=tuple(CONFIGS), default="paper",
                   help="named config: paper (the paper's joint transformer, default) or shipped "
                        "(the run of the shipped checkpoint)")
    g.add_argument("--set", nargs="+", action="extend", default=[], metavar="FIELD=VALUE",
                   help="override any ModelConfig / TrainConfig / recipe field (none: off)")
    for name, (_, f, hint) in settings().items():
        if name in NO_FLAG:
            continue
        flags = ["--" + name.replace("_", "-"), *ALIASES.get(name, ())]
        help = f"{f.metadata['help']} (paper: {format_value(f.default)})"
        if hint is bool:
            g.add_argument(*flags, dest=name, action=argparse.BooleanOptionalAction,
                           default=argparse.SUPPRESS, help=help)
        else:
            g.add_argument(*flags, dest=name, type=_typed(hint), default=argparse.SUPPRESS,
                           choices=tuple(VOCABS) if name == "vocab" else None,
                           metavar=None if name == "vocab" else METAVARS.get(name, "X" if hint is float else "N"),
                           help=help)
    g.add_argument("--no-appearance", dest="appearance_dim", action="store_const", const=None,
                   default=argparse.SUPPRESS, help="leave out the appearance term W_a·φ (no encoder at "
                   "inference; appearance_dim=none)")


def register(sub) -> None:
    p = _config_parser(sub, "train", help="train a Stage 2 checkpoint from packs",
                       description="Train the joint keypose transformer on Stage 2 packs "
                       "(bunraku corpus pack). Uses CUDA when available.")
    p.add_argument("--pack", nargs="+", required=True, metavar="PACK",
                   help="training packs (a file repeated in a later pack, e.g. with generated meshes, is one more copy)")
    p.add_argument("-o", "--output", required=True, metavar="CKPT_DIR")
    p.add_argument("--variant", choices=("joint", "per-layer", "coord-mlp"), default="joint",
                   help="joint (default), per-layer block-diagonal baseline, or coordinate MLP")
    p.add_argument("--warm-start", default=None, metavar="CKPT",
                   help="initialise from a checkpoint (parameter rows copied by name)")
    p.add_argument("--resume", action="store_true", help="continue from CKPT_DIR.work/train_state.pt")
    p.add_argument("--exclude", nargs="+", default=None, metavar="GROUP",
                   help="leave out these same-character groups (hold characters out of a benchmark)")
    p.add_argument("--name", default=None, help="checkpoint name in its record and card (default: the folder name)")
    p.add_argument("--card-results", default=None, metavar="JSON",
                   help="bunraku eval --cv --json output to put in the model card")
    p.add_argument("--force", action="store_true", help="replace an existing checkpoint")
    p.set_defaults(func=_train)

    p = _config_parser(sub, "eval", help="score Stage 2 (the paper's protocol) on bundles, or k-fold CV on packs",
                       description="True-generation per-vertex direction cosine on artist-moved vertices, "
                       "per (layer, parameter, keypose), then per character; mean/median over characters, "
                       "magnitude ratio, characters >= 0.80, per parameter, and the area-weighted cosine.")
    p.add_argument("bundles", nargs="*", metavar="BUNDLES")
    p.add_argument("--checkpoint", default=None, metavar="DIR")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--params", nargs="+", default=None, help="score only these parameter ids")
    p.add_argument("--layers", nargs="+", default=None,
                   help="score only these layers (taxonomy class/subclass or layer name); all stay in the forward pass")
    p.add_argument("--cv", type=int, default=None, metavar="K", help="character-level K-fold CV on --pack")
    p.add_argument("--pack", nargs="+", default=None, metavar="PACK",
                   help="CV packs: each file is scored on the first pack's meshes; its copies in later packs only train")
    p.add_argument("--joint-only", action="store_true", help="CV: skip the per-layer and MLP baselines")
    p.add_argument("--no-pixels", action="store_true",
                   help="skip the pixel score (the artist's pixel change reproduced per key, rendered from the "
                   "bundles; with --cv, BUNDLES give the rigs of the packs' characters)")
    p.add_argument("--sheets", default=None, metavar="DIR",
                   help="write a contact sheet per character (rest | artist | ours | difference at every scored key)")
    p.add_argument("--force", action="store_true", help="replace a --sheets folder this tool wrote")
    p.set_defaults(func=_eval)

    p = sub.add_parser("train-recognizer", help="train the layer recogniser (labels from pixels) on bundles",
                       description="Fit the layer recogniser (bunraku/recognize) on imported bundles: "
                       "labels from the artists' names, each character as drawn, mirrored and recoloured. "
                       "Deterministic; the shipped one is bunraku/recognize/weights.")
    p.add_argument("bundles", nargs="+", metavar="BUNDLES", help="bundles or folders of bundles (bunraku import)")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--all-licences", action="store_true",
                   help="also learn from characters that are not Live2D originals (never for a shipped model)")
    p.add_argument("--card-results", default=None, metavar="JSON",
                   help="benchmarks/measure_recognition.py --json output to put in the model card")
    p.add_argument("--force", action="store_true", help="replace a recogniser this tool wrote")
    p.set_defaults(func=_train_recognizer)


def _card_results(path: str) -> dict:
    """The JSON a measurement script wrote for a model card; one line if it is not one."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: --card-results is not a readable JSON file ({e})") from None
    if not isinstance(d, dict):
        raise UserError(f"{path}: --card-results is not a JSON object")
    return d


def _train_recognizer(args) -> int:
    from bunraku.train.recognizer import train_from_bundles

    results = _card_results(args.card_results) if args.card_results else None
    rec = train_from_bundles(args.bundles, args.output, only_original=not args.all_licences, force=args.force,
                             results=results)
    print(f"wrote {args.output} ({len(rec.record['characters'])} characters, {rec.record['layers']} labelled layers)")
    return 0
