"""Character-level k-fold cross-validation of Stage 2: folds that keep every file of a
character on one side, models and fitted baselines trained on k-1 folds and scored with
the paper's metric (``bunraku.bench.stage2``) on the held-out one."""

from __future__ import annotations

import numpy as np

from bunraku.bench.pixels import evaluate_pixels, summarise_pixels
from bunraku.bench.stage2 import ModelPredictor, evaluate, summarise


def kfold(characters, k: int, seed: int = 0) -> list[int]:
    """Fold index per character, whole same-character groups per fold (groups shuffled
    by ``seed``, then dealt round-robin by decreasing size so folds stay balanced)."""
    groups = sorted({c.group for c in characters})
    rng = np.random.default_rng(seed)
    rng.shuffle(groups)
    size = {g: sum(len(c.records) for c in characters if c.group == g and not c.augmented) for g in groups}
    groups.sort(key=lambda g: -size[g])
    fold_of, load = {}, [0] * k
    for g in groups:
        f = int(np.argmin(load))
        fold_of[g] = f
        load[f] += size[g]
    return [fold_of[c.group] for c in characters]


def cross_validate(characters, vocab: list[str], model_cfgs: dict, train_cfg, k: int = 3,
                   seed: int = 0, baselines: bool = True, progress: bool = True,
                   params: list[str] | None = None, members: int = 1, rigs: dict | None = None,
                   on_sheet=None) -> dict:
    """Character-level k-fold CV. ``model_cfgs`` {name: ModelConfig} are each trained on
    k-1 folds (real and augmented characters; ``members`` models each, as one ensemble:
    ``bunraku.train.loop.train_ensemble``) and scored on the held-out fold's real
    characters; the fitted baselines are fitted on the same training characters and,
    with the oracles, scored on the same held-out ones.
    With ``rigs`` ({character name: the Rig its records were measured on}), every method
    is also scored by the pixel change it reproduces (``bunraku.bench.pixels``) on the
    held-out characters that have a rig, and ``on_sheet`` (as in ``evaluate_pixels``) gets
    the first model's key sheets.
    Returns {"folds": [[names]...], "methods": {name: summary over all held-out
    characters}, "per_fold": {name: [summary per fold]}, and with ``rigs`` "pixels":
    {name: pixel summary over all held-out characters}}."""
    from bunraku.train import baselines as B
    from bunraku.train.loop import support, train_ensemble

    folds = kfold(characters, k, seed)
    triples: dict[str, list] = {}
    per_fold: dict[str, list] = {}
    keys: dict[str, list] = {}
    for f in range(k):
        tr = [c for c, g in zip(characters, folds) if g != f]
        te = [c for c, g in zip(characters, folds) if g == f and not c.augmented]
        if not te:
            continue
        sup = support(tr, vocab)
        predictors = []
        for name, mc in model_cfgs.items():
            model, _ = train_ensemble(tr, vocab, mc, train_cfg, members, progress=progress)
            predictors.append((name, ModelPredictor(model, vocab, train_cfg.bf16, name)))
        if baselines:
            for cls in B.FITTED_BASELINES + B.ORACLES:
                b = cls().fit(tr)
                b.vocab = vocab
                predictors.append((b.name, b))
            built = B.Structural()
            built.vocab = [p for p in built.vocab if p in vocab]
            if built.vocab:
                predictors.append((built.name, built))
        for name, p in predictors:
            t = evaluate(p, te, params=params)
            triples.setdefault(name, []).extend(t)
            per_fold.setdefault(name, []).append(summarise(t, sup))
        if rigs:
            scored_keys = evaluate_pixels(dict(predictors), te, rigs, params=params, on_sheet=on_sheet,
                                          sheet_method=next(iter(model_cfgs), None))
            for name, scored in scored_keys.items():
                keys.setdefault(name, []).extend(scored)
    out = {
        "folds": [[c.name for c, g in zip(characters, folds) if g == f and not c.augmented] for f in range(k)],
        "methods": {n: summarise(t) for n, t in triples.items()},
        "per_fold": per_fold,
    }
    if rigs:
        out["pixels"] = {n: summarise_pixels(scored) for n, scored in keys.items()}
    return out
