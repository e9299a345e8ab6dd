"""Training the layer recogniser (``bunraku.recognize``) on imported rigs.

Labels are the taxonomy subclasses the importer read from the artists' names; a layer
whose names match no rule (its label is the fallback, a guess) is left out of training
and scoring. Each character enters as drawn, mirrored, and recoloured (hair, irises,
clothes and accessories given another hue; skin kept), so the classifier cannot lean on
one character's colours or on which side a part is drawn.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from bunraku.corpus.taxonomy_rules import FALLBACK
from bunraku.recognize.labels import describe, second_input
from bunraku.recognize.model import MLP, PHI_DIMS, STEMS, Pass, Recognizer, stem_of
from bunraku.recognize.names import name_parses

VARIANTS = ("as-drawn", "mirrored", "recoloured")
_RECOLOURED = ("hair/", "eyes/iris", "torso/garment", "torso/accessory", "lower_body/skirt", "head_accessory/")


@dataclass
class Rows:
    """One character's layers as training rows (what ``describe`` gives): ``base`` (L,
    N_BASE + N_VOTES) descriptors and votes, ``cover`` the (L, L) overlaps, ``phi`` (L, D)
    appearance features; ``stem`` (L,) index into STEMS (-1: no parsed label), ``cls``
    the full subclasses (side included); ``group`` its same-character group, ``variant``
    one of VARIANTS."""

    name: str
    group: str
    variant: str
    base: np.ndarray
    cover: np.ndarray
    phi: np.ndarray
    stem: np.ndarray
    cls: list[str]


def parsed(layer, canvas_width: int) -> bool:
    """Whether a layer's label came from a name rule (not the importer's fallback)."""
    return layer.cls != FALLBACK or name_parses(layer, canvas_width)


def _hue_shift(texture: np.ndarray, shift: int) -> np.ndarray:
    hsv = cv2.cvtColor(np.ascontiguousarray(texture[..., :3]), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = ((hsv[..., 0].astype(np.int32) + shift) % 180).astype(np.uint8)
    out = texture.copy()
    out[..., :3] = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return out


def rows_of(rig, name: str, group: str, variant: str, seed: int = 0, segnet=None, encoder=None) -> Rows:
    """The training rows of one rig in one variant. ``segnet``: the segmentation network
    (``bunraku.recognize.votes.load_segnet``; None: no votes); ``encoder``: the appearance
    encoder (default: the recogniser's, ``bunraku.recognize.model.ENCODER``)."""
    if encoder is None:
        from bunraku.animate.appearance import get_encoder
        from bunraku.recognize.model import ENCODER

        encoder = get_encoder(ENCODER)
    W = rig.canvas.width
    tex = [l.texture for l in rig.layers]
    boxes = [l.box for l in rig.layers]
    cls = [l.cls for l in rig.layers]
    if variant == "mirrored":
        tex = [np.ascontiguousarray(t[:, ::-1]) for t in tex]
        boxes = [(W - x - w, y, w, h) for x, y, w, h in boxes]
        cls = [c[:-2] + {"_l": "_r", "_r": "_l"}[c[-2:]] if c.endswith(("_l", "_r")) else c for c in cls]
    elif variant == "recoloured":
        rng = np.random.default_rng(seed)
        shifts = {g: int(rng.integers(20, 160)) for g in _RECOLOURED}
        tex = [next((_hue_shift(t, s) for g, s in shifts.items() if c.startswith(g)), t) for t, c in zip(tex, cls)]
    base, cover, phi = describe(tex, boxes, W, rig.canvas.height, segnet, encoder)
    stem = np.array([STEMS.index(stem_of(c)) if parsed(l, W) else -1 for c, l in zip(cls, rig.layers)], np.int64)
    return Rows(name, group, variant, base, cover, phi, stem, cls)


def _weights(rows: list[Rows]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row weights: every character counts alike (1/sqrt of its layer count, so big rigs
    do not drown small ones) times 1/sqrt of the stem's frequency."""
    y = np.concatenate([r.stem for r in rows])
    keep = y >= 0
    freq = np.bincount(y[keep], minlength=len(STEMS)).astype(np.float64)
    cw = 1.0 / np.sqrt(np.maximum(freq, 1.0))
    w = np.concatenate([np.full(len(r.stem), 1.0 / np.sqrt(max((r.stem >= 0).sum(), 1))) for r in rows])
    w = w * cw[np.maximum(y, 0)]
    return keep, y, w


@dataclass(frozen=True)
class FitConfig:
    """The MLPs' shape and training run (chosen on the CV folds: docs/history/recognition-log.md)."""

    hidden: tuple[int, ...] = (64,)
    epochs: int = 30
    lr: float = 3e-3
    dropout: float = 0.3
    weight_decay: float = 1e-2
    smoothing: float = 0.1
    seeds: tuple[int, ...] = (0, 1, 2)


#: The configuration of the shipped recogniser.
SHIPPED = FitConfig()


def fit_pass(X: np.ndarray, y: np.ndarray, w: np.ndarray, cfg: FitConfig = SHIPPED) -> Pass:
    """An ensemble of MLPs (one per seed) fitted by weighted cross-entropy on rows ``X``
    with stem indices ``y``; deterministic for given seeds (one thread)."""
    import torch

    torch.set_num_threads(1)
    mean = X.mean(axis=0).astype(np.float32)
    std = (X.std(axis=0) + 1e-3).astype(np.float32)
    Z = torch.from_numpy(((X - mean) / std).astype(np.float32))
    Y = torch.from_numpy(y.astype(np.int64))
    Wt = torch.from_numpy((w / w.mean()).astype(np.float32))
    members = []
    epochs, lr = cfg.epochs, cfg.lr
    for seed in cfg.seeds:
        torch.manual_seed(seed)
        dims = (X.shape[1], *cfg.hidden, len(STEMS))
        mods: list = []
        for k in range(len(dims) - 1):
            mods.append(torch.nn.Linear(dims[k], dims[k + 1]))
            if k < len(dims) - 2:
                mods += [torch.nn.ReLU(), torch.nn.Dropout(cfg.dropout)]
        net = torch.nn.Sequential(*mods)
        opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=cfg.weight_decay)
        g = torch.Generator().manual_seed(seed)
        n = len(Z)
        steps = epochs * max(1, n // 256)
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps)
        net.train()
        for _ in range(epochs):
            perm = torch.randperm(n, generator=g)
            for s in range(max(1, n // 256)):
                idx = perm[s * 256:(s + 1) * 256]
                loss = (torch.nn.functional.cross_entropy(net(Z[idx]), Y[idx], reduction="none",
                                                          label_smoothing=cfg.smoothing) * Wt[idx]).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
        lin = [m for m in net if isinstance(m, torch.nn.Linear)]
        members.append(MLP([(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy()) for m in lin]))
    return Pass(mean, std, members)




def fit(rows: list[Rows], cfg: FitConfig = SHIPPED, record: dict | None = None) -> Recognizer:
    """Both passes from the rows of the training characters. Pass 2 learns from face boxes
    and neighbour classes that a pass 1 found without having seen the character (two
    folds by group), so it trusts them as much as they deserve at inference."""
    keep, y, w = _weights(rows)
    phi = np.concatenate([r.phi for r in rows])
    phi_mean = phi.mean(axis=0).astype(np.float32)
    # principal axes by SVD; signs fixed (largest coefficient positive) so bytes repeat
    _, _, vt = np.linalg.svd(phi - phi_mean, full_matrices=False)
    basis = vt[:PHI_DIMS].T
    basis = (basis * np.sign(basis[np.abs(basis).argmax(axis=0), np.arange(basis.shape[1])])).astype(np.float32)
    shell = Recognizer(None, None, phi_mean, basis, {})  # type: ignore[arg-type]
    X1 = [shell.first_input(r.base, r.phi) for r in rows]
    first = fit_pass(np.concatenate(X1)[keep], y[keep], w[keep], cfg)
    groups = sorted({r.group for r in rows})
    half = {g: i % 2 for i, g in enumerate(groups)}
    X2 = []
    inner = {}
    for h in (0, 1):
        tr = [i for i, r in enumerate(rows) if half[r.group] != h]
        if not tr:  # one group only: nothing is unseen, the first pass stands in
            inner[h] = first
            continue
        k, yy, ww = _weights([rows[i] for i in tr])
        inner[h] = fit_pass(np.concatenate([X1[i] for i in tr])[k], yy[k], ww[k],
                            dataclasses.replace(cfg, seeds=cfg.seeds[:1]))
    for x1, r in zip(X1, rows):
        X2.append(second_input(x1, r.cover, inner[half[r.group]].probs(x1))[0])
    second = fit_pass(np.concatenate(X2)[keep], y[keep], w[keep], cfg)
    return Recognizer(first, second, phi_mean, basis, record or {})


def train_from_bundles(paths: list[str], out, only_original: bool = True, force: bool = False,
                       progress: bool = True, results: dict | None = None) -> Recognizer:
    """``bunraku train-recognizer``: rows of every bundle under ``paths`` (only the Live2D
    originals with ``only_original``, the data a shipped model may learn from) in all
    VARIANTS, both passes fitted, written to ``out``/recognizer.safetensors with its
    MODEL_CARD.md (with ``results``, the JSON of ``benchmarks/measure_recognition.py``,
    in its quality section). Deterministic: the same bundles give the same bytes."""
    import shlex
    import sys
    from pathlib import Path

    from safetensors.numpy import save_file
    from tqdm import tqdm

    from bunraku.corpus.characters import licence_category
    from bunraku.errors import UserError
    from bunraku.fsio import atomic_dir
    from bunraku.recognize.model import WEIGHTS_FILE, to_tensors
    from bunraku.recognize.votes import load_segnet
    from bunraku.rig.bundle import load
    from bunraku.train.pack import bundle_group, bundle_name, find_bundles

    bundles = find_bundles(paths)
    segnet = load_segnet()
    from bunraku.animate.appearance import get_encoder
    from bunraku.recognize.model import ENCODER

    encoder = get_encoder(ENCODER)
    rows, used, left_out = [], [], []
    for i, b in enumerate(tqdm(bundles, desc="describe", unit="bundle", disable=not progress)):
        rig = load(b)
        name, group = bundle_name(b), bundle_group(b, rig)
        if only_original and licence_category(group) != "live2d-original":
            left_out.append(name)
            continue
        used.append((name, group))
        rows += [rows_of(rig, name, group, v, seed=i, segnet=segnet, encoder=encoder) for v in VARIANTS]
    if not rows:
        raise UserError(f"{', '.join(paths)}: no bundle to train the recogniser on")
    record = {
        "characters": sorted(n for n, _ in used), "groups": len({g for _, g in used}),
        "left_out": sorted(left_out), "variants": list(VARIANTS),
        "layers": int(sum((r.stem >= 0).sum() for r in rows if r.variant == "as-drawn")),
        "command": "bunraku train-recognizer " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
    }
    record["fit"] = dataclasses.asdict(SHIPPED)
    rec = fit(rows, record=record)
    tensors, meta = to_tensors(rec)
    with atomic_dir(Path(out), force, kind="checkpoint") as tmp:
        save_file(tensors, str(tmp / WEIGHTS_FILE), metadata=meta)
        (tmp / "MODEL_CARD.md").write_text(card(record, results))
    return rec


def card(record: dict, results: dict | None = None) -> str:
    """The recogniser's model card: what it learned from, how to rebuild it, and (given
    ``results`` from ``benchmarks/measure_recognition.py --json``) how good it is."""
    lines = [
        "# Layer recogniser", "",
        "Two passes of three MLPs each (one hidden layer of 64, ReLU) over per-layer pixel descriptors, "
        "the Stage 1 segmentation network's votes and the layer's appearance (EfficientNet-Lite0 "
        f"features on {PHI_DIMS} principal axes) (`bunraku/recognize/`); the second pass adds "
        "the face found by the first and the classes of the layers below and above.", "",
        "## Training data", "",
        f"{len(record['characters'])} characters in {record['groups']} same-character groups, "
        f"{record['layers']} labelled layers, each character {', '.join(record['variants'])}. "
        "Labels: the subclasses the importer read from the artists' names (layers whose names "
        "match no rule are left out).", "",
        "- " + ", ".join(record["characters"]), "",
        "Left out (not Live2D originals): " + (", ".join(record["left_out"]) or "none"), "",
        "## Reproduce", "", f"`{record['command']}`", "",
        "## Quality", "",
    ]
    if results:
        groups = ("face skin", "eyes", "brows", "mouth", "hair", "torso")
        lines += ["Held out (character-level 3-fold CV on the originals; third-party files with the recogniser "
                  "trained on all originals), subclass top-1 over layers with a parsed name:", "",
                  "| labels | layers | top-1 | side | " + " | ".join(groups) + " |",
                  "|---|---:|---:|---:|" + "---:|" * len(groups)]
        for k, v in results.items():
            if isinstance(v, dict) and "stem_top1" in v:
                lines.append(f"| {k} | {v['layers']} | {v['stem_top1']:.3f} | {v['side']:.3f} | "
                             + " | ".join(f"{v[g]:.3f}" for g in groups) + " |")
        if results.get("stage2"):
            members = results.get("stage2_members", "?")
            lines += ["", "Stage 2 direction cosine under each label condition (CV: the shipped Stage 2 "
                      f"configuration, {members} model(s) a fold, trained on the other folds; third-party: the "
                      "shipped checkpoint; docs/recognition.md):", "",
                      "| condition | cos mean | cos median | chars >= 0.80 |", "|---|---:|---:|---:|"]
            for k, v in results["stage2"].items():
                lines.append(f"| {k} | {v['cos_mean']:.3f} | {v['cos_median']:.3f} | {v['usable']}/{v['characters']} |")
        lines.append("")
    lines += ["How it is made and measured: `docs/recognition.md`.", ""]
    return "\n".join(lines)
