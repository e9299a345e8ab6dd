"""The model card (``MODEL_CARD.md``) of a Stage 2 checkpoint that ``bunraku train``
writes. Its inputs are training-side: the checkpoint's record, the packs' manifests (the
training characters and their licence categories), the cross-validation results of
``bunraku eval --cv --json`` and the command that reproduces the run; so it lives with
the training code, and the runtime (``bunraku.animate``) never imports it."""

from __future__ import annotations

from bunraku.animate.checkpoint import upgrade_model_record
from bunraku.animate.model import ModelConfig


def model_card(name: str, record: dict, manifests: list[dict], results: dict | None, command: str) -> str:
    """MODEL_CARD.md text: what the checkpoint is, what it was trained on (with licence
    categories), per-parameter quality when ``results`` (``bunraku eval --cv --json``)
    are given, and the command that reproduces it."""
    m, t = ModelConfig.from_dict(upgrade_model_record(record["model"])), record.get("training", {})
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
          if m.n_blocks else
          ["The keypose model without attention blocks (the paper's coordinate-MLP baseline",
           "configuration): each vertex token goes from its embedding straight to the heads,",
           "one forward pass per (parameter, keypose), Δv = tanh(f_dir)·exp(f_mag).", ""]),
        "## Architecture", "",
        f"- d={m.d_model}, {m.n_blocks} blocks, {m.n_heads} heads, MLP ×{m.mlp_ratio}, "
        f"{m.head_layers}-layer heads, {record.get('parameters', '?'):,} parameters"
        + (" (block-diagonal per-layer variant)" if m.per_layer else ""),
        *([f"- an ensemble of {t['members']} such models, trained alike from seeds "
           f"{', '.join(str(s) for s in t['seeds'])}; its Δv is their mean Δv"]
          if t.get("members", 1) > 1 else []),
        (f"- appearance encoder: `{record['encoder']}` ({m.appearance_dim}-d, frozen, mean-pooled)"
         if m.appearance_dim is not None else "- no appearance term (W_a·φ left out; no encoder runs)"),
        *([f"- layer-subclass embedding: {m.class_dim}-d"] if m.class_dim is not None else []),
        *(["- input: the class-mean motion prior of each layer (prior.json)"] if m.motion_prior else []),
        *([f"- input: γ{m.group_freqs} of each vertex's position in its part group's box"]
          if m.group_freqs is not None else []),
        *([f"- input: γ{m.anchor_freqs} of each vertex's position in its character's face box and torso box"]
          if m.anchor_freqs is not None else []),
        f"- vocabulary ({m.vocab_size} parameters, list order = embedding index): see vocab.json", "",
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
