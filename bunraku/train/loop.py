"""Stage 2 training loop (paper §3.4 "Training objective").

AdamW at lr 2e-4, Eq. 14's loss, 30 epochs by default. Each sample is one
(character, parameter, keypose) record with at most 28 vertices a layer and 48 layers a
character (T <= 1200), resampled every epoch. Samples are batched by similar token count
(less padding: a step padded to ~600 tokens was measured 2.6x cheaper than one padded to
1,200). Seeds fix the subsampling, the batch order and the initialisation. CUDA is used
when available. Progress on a tqdm bar; one CSV row per step; a resumable state file
after every epoch.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from bunraku.animate.data import MODEL_INPUTS, MOVE_GATE, Character, collate, layer_amplitudes, make_sample
from bunraku.animate.infer import autocast, device_for
from bunraku.animate.model import KeyposeEnsemble, KeyposeTransformer, ModelConfig, config_field, stage2_loss
from bunraku.fsio import write_file

STATE = "train_state.pt"


@dataclass
class TrainConfig:
    """One training run (one model; ``train_ensemble`` runs it from consecutive seeds).
    The defaults are the paper's recipe."""

    epochs: int = config_field(30, "epochs")
    lr: float = config_field(2e-4, "AdamW learning rate")
    weight_decay: float = config_field(0.01, "AdamW weight decay")
    batch: int = config_field(8, "characters per step")
    max_vertices: int = config_field(28, "vertices a layer per sample")
    max_layers: int = config_field(48, "layers a character per sample")
    max_tokens: int = config_field(1200, "tokens a sample")
    rho: float = config_field(0.0, "amplitude weighting exponent ρ of Eq. 14")
    balanced: bool = config_field(False, "weigh moving and still layers alike in the loss "
                                  "(bunraku.animate.model.stage2_loss)")
    displacement: float = config_field(0.0, "weight of the loss term on the displacement itself "
                                       "(bunraku.animate.model.displacement_loss)")
    seed: int = config_field(0, "random seed (subsampling, batch order, initialisation)")
    bf16: bool = config_field(False, "bfloat16 autocast")
    threads: int | None = config_field(None, "torch CPU threads (none: torch's)")
    max_steps: int | None = config_field(None, "stop after this many steps (none: run every epoch)")


def training_items(characters: list[Character], vocab: list[str]) -> list[tuple[int, int]]:
    """(character index, record index) of every record whose parameter is in ``vocab``."""
    return [
        (ci, ri)
        for ci, c in enumerate(characters)
        for ri, r in enumerate(c.records)
        if r.param in vocab
    ]


def support(characters: list[Character], vocab: list[str]) -> dict[str, int]:
    """Moving-layer records per parameter (the paper's "support")."""

    out = {p: 0 for p in vocab}
    for c in characters:
        for r in c.records:
            if r.param in out:
                out[r.param] += int((layer_amplitudes(c, r.offsets) > MOVE_GATE / 2).sum())
    return out


def median_log_amplitude(characters: list[Character], items: list[tuple[int, int]]) -> float:
    """Median over (layer, record) of log a_i, a_i floored as in the loss."""
    from bunraku.animate.model import AMPLITUDE_FLOOR

    amps = [layer_amplitudes(characters[ci], characters[ci].records[ri].offsets) for ci, ri in items]
    return float(np.median(np.log(np.maximum(np.concatenate(amps), AMPLITUDE_FLOOR))))


def _batches(samples, batch: int, rng: np.random.Generator):
    """Group samples of similar length: sort by token count inside random windows of
    8 batches, cut into batches, shuffle the batches."""
    order = rng.permutation(len(samples))
    out = []
    win = batch * 8
    for i in range(0, len(order), win):
        chunk = sorted(order[i : i + win], key=lambda j: len(samples[j].vertices))
        out += [chunk[k : k + batch] for k in range(0, len(chunk), batch)]
    rng.shuffle(out)
    return out


def train(
    characters: list[Character],
    vocab: list[str],
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    out_dir: Path | None = None,
    resume: bool = False,
    init: KeyposeTransformer | None = None,
    device: str | None = None,
    progress: bool = True,
    log_name: str = "train_log.csv",
) -> tuple[KeyposeTransformer, dict]:
    """Train a model on the records of ``characters``; returns it and a summary
    (steps, seconds, final loss). With ``out_dir``, writes ``train_log.csv`` there and a
    resumable ``train_state.pt`` after each epoch (``resume`` continues from it)."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    dev = device_for(device)
    torch.manual_seed(cfg.seed)
    model = KeyposeTransformer(model_cfg)
    if init is not None:
        model.load_state_dict(init.state_dict(), strict=True)
    items = training_items(characters, vocab)
    if not items:
        raise ValueError("no training records for this vocabulary")
    if model_cfg.motion_prior:
        # Fitted on exactly the training characters (a resumed run refits the same one).
        from bunraku.animate.prior import MotionPrior

        model.prior = init.prior if init is not None and init.prior is not None else MotionPrior.fit(characters, vocab)
    if init is None:
        # Start the log-amplitude head at the training median of log a_i, so the first
        # steps are not spent moving a scalar by ~5 and the trunk learns directions sooner.
        with torch.no_grad():
            model.f_mag[-1].bias.fill_(median_log_amplitude(characters, items))
    model.to(dev).train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    pidx = {p: i for i, p in enumerate(vocab)}
    priors = {}
    if model.prior is not None:
        for ci, ri in items:
            r = characters[ci].records[ri]
            priors[(ci, ri)] = model.prior.layer_vectors(characters[ci], r.param, r.qbar)
    start_epoch, step = 0, 0
    state_path = out_dir / STATE if out_dir else None
    if resume and state_path and state_path.is_file():
        st = torch.load(state_path, map_location=dev, weights_only=False)
        model.load_state_dict(st["model"], strict=True)
        opt.load_state_dict(st["optim"])
        start_epoch, step = st["epoch"], st["step"]
    log = None
    if out_dir:
        out_dir.mkdir(parents=True, exist_ok=True)
        log_path = out_dir / log_name
        new = not (resume and log_path.is_file())
        log = open(log_path, "w" if new else "a", newline="")
        writer = csv.writer(log)
        if new:
            writer.writerow(["epoch", "step", "loss", "tokens", "seconds"])
    t_start = time.perf_counter()
    last_loss = float("nan")
    total = cfg.epochs * int(np.ceil(len(items) / cfg.batch))
    bar = tqdm(total=min(total, cfg.max_steps or total), initial=step, disable=not progress,
               desc="train", unit="step", leave=False)
    try:
        for epoch in range(start_epoch, cfg.epochs):
            rng = np.random.default_rng([cfg.seed, epoch])
            samples = []
            for ci, ri in items:
                c, r = characters[ci], characters[ci].records[ri]
                samples.append(make_sample(c, pidx[r.param], r.qbar, r.offsets, rng,
                                           cfg.max_vertices, cfg.max_layers, cfg.max_tokens,
                                           priors.get((ci, ri))))
            for idx in _batches(samples, cfg.batch, rng):
                t0 = time.perf_counter()
                b = collate([samples[j] for j in idx], dev)
                with autocast(dev, cfg.bf16):
                    u, s = model(*(b[k] for k in MODEL_INPUTS))
                loss = stage2_loss(u.float(), s.float(), b["target"], b["amplitude"], b["valid"], cfg.rho,
                                   balanced=cfg.balanced, lambda_d=cfg.displacement)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                last_loss = float(loss.detach())
                if log:
                    writer.writerow([epoch, step, f"{last_loss:.6f}", int(b["valid"].sum()),
                                     f"{time.perf_counter() - t0:.4f}"])
                bar.update(1)
                bar.set_postfix(epoch=epoch, loss=f"{last_loss:.4f}")
                if cfg.max_steps and step >= cfg.max_steps:
                    break
            if state_path:
                state = {"model": model.state_dict(), "optim": opt.state_dict(), "epoch": epoch + 1, "step": step}
                write_file(state_path, lambda p, state=state: torch.save(state, p), overwrite=True)
            if cfg.max_steps and step >= cfg.max_steps:
                break
    finally:
        bar.close()
        if log:
            log.close()
    model.eval()
    return model, {
        "steps": step, "seconds": round(time.perf_counter() - t_start, 1),
        "final_loss": last_loss, "records": len(items), "train_config": dataclasses.asdict(cfg),
        "device": str(dev),
    }


def train_ensemble(
    characters: list[Character],
    vocab: list[str],
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    members: int = 1,
    out_dir: Path | None = None,
    resume: bool = False,
    init: KeyposeTransformer | None = None,
    device: str | None = None,
    progress: bool = True,
) -> tuple[KeyposeTransformer | KeyposeEnsemble, dict]:
    """``members`` models trained alike by ``train`` from seeds ``cfg.seed``,
    ``cfg.seed + 1``, ..., as one ``KeyposeEnsemble`` (one member: that model). With
    ``out_dir``, member k logs and keeps its resumable state in ``out_dir / f"member{k}"``."""
    if members == 1:
        return train(characters, vocab, model_cfg, cfg, out_dir, resume, init, device, progress)
    models, infos = [], []
    for k in range(members):
        m, info = train(characters, vocab, model_cfg, dataclasses.replace(cfg, seed=cfg.seed + k),
                        out_dir / f"member{k}" if out_dir is not None else None, resume, init, device, progress)
        models.append(m)
        infos.append(info)
    ens = KeyposeEnsemble(model_cfg, members)
    for dst, src in zip(ens.members, models):
        dst.load_state_dict(src.state_dict(), strict=True)
    ens.prior = models[0].prior  # fitted on the same characters: identical for every member
    ens.to(next(models[0].parameters()).device).eval()
    return ens, {
        "members": members, "seeds": [i["train_config"]["seed"] for i in infos],
        "steps": sum(i["steps"] for i in infos), "seconds": round(sum(i["seconds"] for i in infos), 1),
        "final_loss": float(np.mean([i["final_loss"] for i in infos])), "records": infos[0]["records"],
        "train_config": infos[0]["train_config"], "device": infos[0]["device"],
    }
