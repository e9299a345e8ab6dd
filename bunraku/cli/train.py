"""``bunraku train`` (a Stage 2 checkpoint from packs) and ``bunraku eval`` (the paper's
protocol on bundles, or character-level k-fold CV on packs)."""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
from pathlib import Path

from bunraku.errors import UserError

VOCABS = {"8": "VOCAB_8", "24": "VOCAB_24"}


def _vocab(name: str) -> list[str]:
    import bunraku.rig.parameters as P

    return list(getattr(P, VOCABS[name]))


def load_packs(paths: list[str]):
    """All characters of the packs (one encoder across them) and their manifests.

    A file that an earlier pack already holds (the same character with the other mesh:
    ``corpus pack --mesh generated``) comes in as a training-only copy, flagged
    ``augmented = "mesh:<mesh>"``: it is trained on, and cross-validation scores each file
    once, on the first pack's meshes, and never trains on a held-out group's copies."""
    from bunraku.train.pack import read_pack

    chars, manifests, seen = [], [], set()
    for p in paths:
        c, m = read_pack(p)
        chars += [dataclasses.replace(x, augmented=f"mesh:{m['mesh']}")
                  if x.name in seen and not x.augmented else x for x in c]
        seen |= {x.name for x in c if not x.augmented}
        manifests.append(m)
    encs = {m["encoder"] for m in manifests}
    if len(encs) > 1:
        raise UserError(f"--pack: the packs use different appearance encoders ({', '.join(sorted(encs))})")
    return chars, manifests


def _model_cfg(args, feature_dim: int, vocab: list[str]):
    from bunraku.train import baselines as B
    from bunraku.animate.model import ModelConfig

    cfg = ModelConfig(vocab_size=len(vocab), d_model=args.d_model, n_blocks=args.blocks,
                      n_heads=args.heads, appearance_dim=feature_dim, class_dim=args.class_dim,
                      motion_prior=args.motion_prior, appearance=not args.no_appearance,
                      group_freqs=args.group_freqs, anchor_freqs=args.anchor_freqs)
    if getattr(args, "variant", "joint") == "per-layer":
        cfg = B.per_layer_config(cfg)
    elif getattr(args, "variant", "joint") == "coord-mlp":
        cfg = B.coordinate_mlp_config(cfg)
    return cfg


def _members(args) -> int:
    if args.members < 1:
        raise UserError(f"--members {args.members}: needs at least 1")
    return args.members


def _train_cfg(args):
    from bunraku.train.loop import TrainConfig

    return TrainConfig(epochs=args.epochs, lr=args.lr, batch=args.batch, seed=args.seed,
                       bf16=args.bf16, rho=args.rho, balanced=args.balanced_loss,
                       max_steps=args.max_steps, threads=args.threads,
                       max_vertices=args.max_vertices, max_layers=args.max_layers,
                       max_tokens=args.max_tokens)


def model_card(name: str, record: dict, manifests: list[dict], results: dict | None, command: str) -> str:
    """MODEL_CARD.md text: what the checkpoint is, what it was trained on (with licence
    categories), per-parameter quality when ``results`` (``bunraku eval --cv --json``)
    are given, and the command that reproduces it."""
    m, t = record["model"], record.get("training", {})
    # One entry per character file: the same file may come in several packs (meshes).
    out = set(record.get("excluded_groups", []))
    chars = list({c["name"]: c for man in manifests for c in man["characters"]
                  if not c.get("augmented") and c["group"] not in out}.values())
    cats: dict[str, list[str]] = {}
    for c in chars:
        cats.setdefault(c.get("licence", "unknown"), []).append(c["name"])
    lines = [
        f"# Stage 2 checkpoint `{name}`", "",
        *(["Joint multi-layer keypose transformer (paper §3.4): one token per mesh vertex of every",
            "layer, one forward pass per (parameter, keypose), Δv = tanh(f_dir)·exp(f_mag).", ""]
          if m["n_blocks"] else
          ["The keypose model without attention blocks (the paper's coordinate-MLP baseline",
           "configuration): each vertex token goes from its embedding straight to the heads,",
           "one forward pass per (parameter, keypose), Δv = tanh(f_dir)·exp(f_mag).", ""]),
        "## Architecture", "",
        f"- d={m['d_model']}, {m['n_blocks']} blocks, {m['n_heads']} heads, MLP ×{m['mlp_ratio']}, "
        f"{m['head_layers']}-layer heads, {record.get('parameters', '?'):,} parameters"
        + (" (block-diagonal per-layer variant)" if m.get("per_layer") else ""),
        *([f"- an ensemble of {t['members']} such models, trained alike from seeds "
           f"{', '.join(str(s) for s in t['seeds'])}; its Δv is their mean Δv"]
          if t.get("members", 1) > 1 else []),
        (f"- appearance encoder: `{record['encoder']}` ({m['appearance_dim']}-d, frozen, mean-pooled)"
         if m.get("appearance", True) else "- no appearance term (W_a·φ left out; no encoder runs)"),
        *([f"- layer-subclass embedding: {m['class_dim']}-d"] if m.get("class_dim") else []),
        *(["- input: the class-mean motion prior of each layer (prior.json)"] if m.get("motion_prior") else []),
        *([f"- input: γ{m['group_freqs']} of each vertex's position in its part group's box"]
          if m.get("group_freqs", -1) >= 0 else []),
        *([f"- input: γ{m['anchor_freqs']} of each vertex's position in its character's face box and torso box"]
          if m.get("anchor_freqs", -1) >= 0 else []),
        f"- vocabulary ({m['vocab_size']} parameters, list order = embedding index): see vocab.json", "",
        "## Training data", "",
        f"{len(chars)} characters in {len({c['group'] for c in chars})} same-character groups; "
        f"mesh: {', '.join(sorted({man['mesh'] for man in manifests}))}; augmented copies: "
        f"{len({c['name'] for man in manifests for c in man['characters'] if c.get('augmented') and c['group'] not in out})}."
        + (f" Left out (`--exclude`): {', '.join(sorted(out))}." if out else ""), "",
    ]
    for cat, names in sorted(cats.items()):
        lines.append(f"- {cat}: {', '.join(sorted(names))}")
    lines += ["", "## Training run", "",
              f"{t.get('steps', '?')} AdamW steps ({t.get('train_config', {}).get('epochs', '?')} epochs, "
              f"lr {t.get('train_config', {}).get('lr', '?')}) in {t.get('seconds', '?')} s on "
              f"{t.get('device', '?')}; final loss {t.get('final_loss', float('nan')):.4f}.", "",
              "Support (moving-layer records per parameter in training):", "",
              "| parameter | support |", "|---|---|"]
    for p, n in record.get("support", {}).items():
        lines.append(f"| {p} | {n} |")
    if results:
        from bunraku.bench.stage2 import format_table

        lines += ["", "## Quality (character-level cross-validation, held-out characters)", "",
                  results.get("note", ""), "",
                  format_table(list(results["methods"].items())), "",
                  "Per parameter (this configuration, held out):", "",
                  "| parameter | cos | area-cos | mag median | characters |", "|---|---|---|---|---|"]
        own = results["methods"].get(results.get("model_row", ""), {})
        for p, s in own.get("per_param", {}).items():
            lines.append(f"| {p} | {s['cos']:.3f} | {s['cos_area']:.3f} | {s['mag_median']:.3f} | {s['characters']} |")
    else:
        lines += ["", "## Quality", "", "Not evaluated with this checkpoint (run `bunraku eval`)."]
    lines += ["", "## Reproduce", "", "```", command, "```", ""]
    return "\n".join(lines)


def _train(args) -> int:
    from bunraku.animate.checkpoint import load as load_ckpt
    from bunraku.animate.checkpoint import save, warm_start
    from bunraku.animate.model import KeyposeTransformer, count_parameters
    from bunraku.train.loop import support, train_ensemble

    out = Path(args.output)
    members = _members(args)
    if out.exists() and not args.force and not args.resume:
        raise UserError(f"{out}: already exists (pass --force to replace it, or --resume)")
    chars, manifests = load_packs(args.pack)
    if args.exclude:
        missing = sorted(set(args.exclude) - {c.group for c in chars})
        if missing:
            raise UserError(f"--exclude: no character of group {', '.join(missing)} in the packs")
        chars = [c for c in chars if c.group not in args.exclude]
        if not chars:
            raise UserError("--exclude: it leaves no character to train on")
    vocab = _vocab(args.vocab)
    cfg = _model_cfg(args, manifests[0]["feature_dim"], vocab)
    init = None
    if args.warm_start:
        src = load_ckpt(args.warm_start)
        init = KeyposeTransformer(cfg)
        shared = warm_start(init, vocab, src)
        print(f"warm start from {args.warm_start}: {len(shared)} parameter rows by name")
    work = out.with_name(out.name + ".work")
    model, info = train_ensemble(chars, vocab, cfg, _train_cfg(args), members, out_dir=work,
                                 resume=args.resume, init=init)
    results = json.loads(Path(args.card_results).read_text()) if args.card_results else None
    record_extra = {"name": args.name or out.name, "parameters": count_parameters(model), "training": info,
                    "support": support(chars, vocab), "packs": [m.get("mesh") for m in manifests],
                    "excluded_groups": sorted(args.exclude or [])}
    command = "bunraku " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if args.command_line is None else args.command_line
    record = {"model": cfg.to_dict(), "encoder": manifests[0]["encoder"], **record_extra}
    card = model_card(args.name or out.name, record, manifests, results, command)
    logs = ({"train_log.csv": work / "train_log.csv"} if members == 1 else
            {f"train_log_member{k}.csv": work / f"member{k}" / "train_log.csv" for k in range(members)})
    save(out, model, vocab, manifests[0]["encoder"], record_extra, card, overwrite=True,
         files={name: log.read_bytes() for name, log in logs.items()})
    print(f"wrote {out} ({info['steps']} steps, {info['seconds']} s, final loss {info['final_loss']:.4f})")
    return 0


def _characters_from_bundles(paths: list[str], encoder: str):
    from bunraku.animate.appearance import FeatureCache, get_encoder
    from bunraku.train.pack import bundle_group, bundle_name, find_bundles
    from bunraku.rig.bundle import load
    from bunraku.animate.data import character_from_rig

    cache = FeatureCache(get_encoder(encoder))
    out = []
    for b in find_bundles(paths):
        rig = load(b)
        c = character_from_rig(rig, bundle_name(b), cache.features([l.texture for l in rig.layers]))
        c.group = bundle_group(b, rig)
        out.append(c)
    return out


def _print_summary(title: str, s: dict) -> None:
    print(f"{title}: {s['characters']} characters, cos mean {s['cos_mean']:.3f} median {s['cos_median']:.3f}, "
          f"area-weighted mean {s['cos_area_mean']:.3f} median {s['cos_area_median']:.3f}, "
          f"magnitude ratio median {s['mag_median']:.3f}, {s['usable']} characters >= 0.80")
    for p, v in s["per_param"].items():
        print(f"  {p:18s} cos {v['cos']:.3f}  area {v['cos_area']:.3f}  mag {v['mag_median']:.3f}  "
              f"chars {v['characters']}  support {v['support']}")


def _eval(args) -> int:
    from bunraku.bench.stage2 import ModelPredictor, evaluate, format_table, summarise
    from bunraku.train.eval import cross_validate

    if args.cv:
        if not args.pack:
            raise UserError("--cv: needs --pack PACK...")
        chars, manifests = load_packs(args.pack)
        vocab = _vocab(args.vocab)
        base = _model_cfg(args, manifests[0]["feature_dim"], vocab)
        from bunraku.train import baselines as B

        cfgs = {"joint": base}
        if not args.joint_only:
            cfgs["per-layer (block-diagonal)"] = B.per_layer_config(base)
            cfgs["coordinate MLP"] = B.coordinate_mlp_config(base)
        res = cross_validate(chars, vocab, cfgs, _train_cfg(args), k=args.cv, seed=args.seed, params=args.params,
                             members=_members(args))
        res["model_row"] = "joint"
        if args.json:
            print(json.dumps(res, indent=1))
        else:
            print(format_table(list(res["methods"].items())))
        return 0
    if not args.checkpoint or not args.bundles:
        raise UserError("bunraku eval: give --checkpoint DIR and BUNDLES (or --cv K --pack PACK...)")
    from bunraku.animate.checkpoint import load as load_ckpt

    ckpt = load_ckpt(args.checkpoint)
    chars = _characters_from_bundles(args.bundles, ckpt.encoder)
    data_params = sorted({r.param for c in chars for r in c.records})
    unmapped = [p for p in data_params if p not in ckpt.vocab]
    triples = evaluate(ModelPredictor(ckpt.model, ckpt.vocab, args.bf16), chars, args.params, args.layers)
    s = summarise(triples, ckpt.record.get("support"))
    s["unmapped_parameters"] = unmapped
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        _print_summary(str(ckpt.path), s)
        if unmapped:
            print(f"not in the checkpoint's vocabulary (not scored): {', '.join(unmapped)}")
    return 0


def _model_options(p) -> None:
    p.add_argument("--vocab", choices=tuple(VOCABS), default="8", help="parameter vocabulary (default 8)")
    p.add_argument("--d-model", type=int, default=256, help="model width (default 256, the paper's)")
    p.add_argument("--blocks", type=int, default=6, help="transformer blocks (default 6)")
    p.add_argument("--heads", type=int, default=4, help="attention heads (default 4)")
    p.add_argument("--epochs", type=int, default=30, help="epochs (default 30, the paper's)")
    p.add_argument("--lr", type=float, default=2e-4, help="AdamW learning rate (default 2e-4)")
    p.add_argument("--batch", type=int, default=8, help="characters per step (default 8)")
    p.add_argument("--rho", type=float, default=0.0, help="amplitude weighting exponent ρ (default 0)")
    p.add_argument("--class-dim", type=int, default=0,
                   help="width of the layer-subclass embedding added to each token (default 0: the paper's token)")
    p.add_argument("--motion-prior", action="store_true",
                   help="give each token its layer's class-mean prior displacement (bunraku.animate.prior)")
    p.add_argument("--group-freqs", type=int, default=-1, metavar="M",
                   help="give each token γ_M of its position in its part group's box (eyes of one side, "
                        "mouth, ...; bunraku.animate.model.group_position); default -1: off")
    p.add_argument("--anchor-freqs", type=int, default=-1, metavar="M",
                   help="give each token γ_M of its position in its character's face box and torso box "
                        "(bunraku.animate.model.anchor_position); default -1: off")
    p.add_argument("--no-appearance", action="store_true",
                   help="leave out the appearance term W_a·φ (no encoder at inference)")
    p.add_argument("--balanced-loss", action="store_true",
                   help="weigh moving and still layers alike in the loss (see bunraku.animate.model.stage2_loss)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--members", type=int, default=1, metavar="K",
                   help="train K models alike from seeds SEED..SEED+K-1 and average their Δv "
                        "(an ensemble; default 1)")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    p.add_argument("--max-vertices", type=int, default=28, help="vertices a layer per sample (default 28)")
    p.add_argument("--max-layers", type=int, default=48, help="layers a character per sample (default 48)")
    p.add_argument("--max-tokens", type=int, default=1200, help="tokens a sample (default 1200)")


def register(sub) -> None:
    p = sub.add_parser("train", help="train a Stage 2 checkpoint from packs",
                       description="Train the joint keypose transformer on Stage 2 packs "
                       "(bunraku corpus pack). Uses CUDA when available.")
    p.add_argument("--pack", nargs="+", required=True, metavar="PACK",
                   help="training packs (a file repeated in a later pack, e.g. with generated meshes, is one more copy)")
    p.add_argument("-o", "--output", required=True, metavar="CKPT_DIR")
    _model_options(p)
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
    p.add_argument("--command-line", default=None, help=argparse_hidden())
    p.add_argument("--force", action="store_true", help="replace an existing checkpoint")
    p.set_defaults(func=_train)

    p = sub.add_parser("eval", help="score Stage 2 (the paper's protocol) on bundles, or k-fold CV on packs",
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
    _model_options(p)
    p.set_defaults(func=_eval)


def argparse_hidden():
    import argparse

    return argparse.SUPPRESS
