"""Stage 2 inference: every (parameter, keypose) pass of one character -> Rig tracks.

One forward pass per (parameter, non-rest key) over all layers at once (13 passes for the
8-parameter vocabulary). The passes run one at a time: on 2 CPU cores one batch of all 13
was measured 0-17% slower than 13 calls and 5-10x the memory (docs/stack.md).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time

import numpy as np
import torch

from bunraku.animate.appearance import FeatureCache, get_encoder
from bunraku.animate.checkpoint import Checkpoint
from bunraku.animate.closure import EYE_PARAMS, with_eye_closure
from bunraku.animate.data import MODEL_INPUTS, Character, character_from_rig, collate, make_sample
from bunraku.animate.follow import face_follow
from bunraku.animate.model import KeyposeTransformer, displacement
from bunraku.rig.model import Parameter, Rig, Track
from bunraku.rig.parameters import STANDARD, canonical_id


def device_for(name: str | None = None) -> torch.device:
    """``name`` if given, else CUDA when available, else CPU."""
    if name:
        return torch.device(name)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def autocast(device: torch.device, bf16: bool):
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def keypose_plan(rig: Rig, vocab: list[str]) -> list[tuple[str, Parameter, list[float]]]:
    """(vocabulary id, the rig's Parameter or a standard one, non-rest keys) per parameter:
    the range's ends that differ from the default (both ends for the angles, the one
    non-rest end for [0, 1] parameters). A rig parameter whose canonical id is in the
    vocabulary keeps its own id and declared range; an eye whose range goes on below 0
    (to -0.5 on some real rigs, "shut tight") is keyed at 0, the shut eye, and the runtime
    holds it shut below."""
    by_canon = {canonical_id(p.id): p for p in rig.parameters}
    plan = []
    for pid in vocab:
        p = by_canon.get(pid)
        if p is None:
            if pid not in STANDARD:
                continue
            s = STANDARD[pid]
            p = Parameter(pid, float(s.min), float(s.default), float(s.max))
        lo = 0.0 if pid in EYE_PARAMS and p.min < 0.0 <= p.default else p.min
        keys = [k for k in (lo, p.max) if abs(k - p.default) > 1e-9]
        plan.append((pid, p, keys))
    return plan


@torch.no_grad()
def predict_passes(
    model: KeyposeTransformer,
    vocab: list[str],
    character: Character,
    passes: list[tuple[str, float]],
    device: torch.device | None = None,
    bf16: bool = False,
) -> list[np.ndarray]:
    """Predicted Δv (V, 2) float32 frame units for each (vocabulary id, q̄) pass of
    ``model`` (in eval mode; ``vocab`` its parameter vocabulary), every vertex a token."""
    device = device or next(model.parameters()).device
    out = []
    for pid, qbar in passes:
        prior = model.prior.layer_vectors(character, pid, qbar) if model.prior is not None else None
        s = make_sample(character, vocab.index(pid), qbar, prior=prior)
        batch = collate([s], device)
        with autocast(device, bf16):
            u, lg = model(*(batch[k] for k in MODEL_INPUTS))
        full = np.zeros((len(character.vertices), 2), np.float32)
        full[s.vidx] = displacement(u.float(), lg.float())[0].cpu().numpy()
        out.append(full)
    return out


def animate_rig(
    rig: Rig,
    ckpt: Checkpoint,
    static_layers: set[str] | None = None,
    keep_tracks: bool = False,
    bf16: bool = False,
    cache: FeatureCache | None = None,
    timings: dict | None = None,
    eye_closure: bool = False,
    follow_face: bool = False,
) -> Rig:
    """A copy of ``rig`` whose tracks for the checkpoint's parameters are predicted.

    ``static_layers``: layer ids that must not move (backgrounds, props): no tracks.
    ``keep_tracks``: keep the input's tracks of parameters the model does not predict
    (only meaningful when the meshes are the input's own). ``timings``, if given,
    receives the seconds spent in "features" and "forwards". ``eye_closure``: each blink
    parameter's shut key (0 or below) moves the eye's white, iris and lash layers by
    ``bunraku.animate.closure`` instead of the model. ``follow_face``: on the head turns
    the features drawn on the face move with the face skin (``bunraku.animate.follow``)."""
    t0 = time.perf_counter()
    if ckpt.model.cfg.appearance:
        cache = cache or FeatureCache(get_encoder(ckpt.encoder))
        feats = cache.features([l.texture for l in rig.layers])
    else:
        feats = np.zeros((len(rig.layers), 0), np.float32)
    character = character_from_rig(rig, rig.meta.get("name", "input"), feats, with_records=False)
    t1 = time.perf_counter()
    plan = keypose_plan(rig, ckpt.vocab)
    passes, where = [], []
    for pid, p, keys in plan:
        for k in keys:
            passes.append((pid, p.unit(k)))
            where.append((pid, k))
    preds = predict_passes(ckpt.model, ckpt.vocab, character, passes, bf16=bf16)
    if eye_closure:
        preds = [with_eye_closure(character.vertices, character.starts, character.cls, pid, off)
                 if k <= 0.0 else off for (pid, k), off in zip(where, preds)]
    if follow_face:
        tris = [l.mesh.triangles for l in rig.layers]
        preds = face_follow(character.vertices, character.starts, character.cls, tris,
                            [(pid, off) for (pid, _), off in zip(where, preds)])
    t2 = time.perf_counter()
    if timings is not None:
        timings["features"] = t1 - t0
        timings["forwards"] = t2 - t1
    predicted_ids = {p.id for _, p, _ in plan}
    params = [p for p in rig.parameters if p.id not in predicted_ids] + [p for _, p, _ in plan]
    tracks = [t for t in rig.tracks if keep_tracks and t.parameter not in predicted_ids]
    static_layers = static_layers or set()
    for pid, p, keys in plan:
        all_keys = sorted(set(keys) | {p.default})
        for li, layer in enumerate(rig.layers):
            if layer.id in static_layers or layer.mesh.vertex_count == 0:
                continue
            a, b = character.starts[li], character.starts[li + 1]
            offs = []
            for k in all_keys:
                if abs(k - p.default) <= 1e-9:
                    offs.append(np.zeros((b - a, 2), np.float32))
                else:
                    offs.append(preds[where.index((pid, k))][a:b])
            tracks.append(Track(layer.id, p.id, np.array(all_keys, np.float32), np.stack(offs)))
    meta = dict(rig.meta)
    meta["stage2"] = {
        "checkpoint": ckpt.record.get("name", str(ckpt.path.name)),
        "encoder": ckpt.encoder,
        "passes": len(passes),
        "precision": "bf16" if bf16 else "fp32",
    }
    return dataclasses.replace(rig, parameters=params, tracks=tracks, meta=meta)
