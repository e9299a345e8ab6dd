"""Saving and loading the decomposer's networks with their metadata (safetensors).

A network class provides ``arch()`` (a JSON record), ``from_arch(record)`` and
``trainable_state()`` (what training changed: for the segmentation network the decoder
and the tuned encoder blocks; the rest of its encoder comes from its PyPI package).
Loading checks that every stored tensor is used and every trainable tensor is loaded
with the right shape; a mismatch is one line, never a silently half-loaded model."""

from __future__ import annotations

import json
from pathlib import Path

from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from bunraku.decompose.learned.net import SegNet
from bunraku.errors import UserError
from bunraku.fsio import write_file

WEIGHTS_NAME = "segnet.safetensors"
HEADER_KEY = "bunraku"


def save_weights(net: nn.Module, meta: dict, path: Path) -> None:
    """``meta``: JSON-serialisable (labels, input size, draw-order table, provenance)."""
    tensors = {k: v.detach().contiguous() for k, v in net.trainable_state().items()}
    # One metadata entry: safetensors writes several in hash-map order, which changes from
    # one process to the next, and the same weights must give the same bytes.
    header = json.dumps({"arch": net.arch(), "meta": meta})
    write_file(path, lambda tmp: save_file(tensors, str(tmp), metadata={HEADER_KEY: header}), overwrite=True)


def load_weights(path: Path, cls: type = SegNet) -> tuple[nn.Module, dict]:
    """(network of class ``cls`` in eval mode, meta)."""
    try:
        with safe_open(str(path), "pt") as f:
            header = json.loads((f.metadata() or {})[HEADER_KEY])
        arch, meta = header["arch"], header["meta"]
        tensors = load_file(str(path))
    except (OSError, KeyError, TypeError, ValueError, SafetensorError) as e:
        raise UserError(f"{path}: not a decomposer weights file ({type(e).__name__}: {e})") from None
    try:
        net = cls.from_arch(arch)
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{path}: not a {cls.__name__} architecture record ({e})") from None
    want = net.trainable_state()
    missing = sorted(set(want) - set(tensors))
    unused = sorted(set(tensors) - set(want))
    bad = sorted(k for k in set(want) & set(tensors) if want[k].shape != tensors[k].shape)
    if missing or unused or bad:
        raise UserError(f"{path}: weights do not fit the network (missing {missing[:3]}, "
                        f"unused {unused[:3]}, wrong shape {bad[:3]})")
    state = net.state_dict()
    state.update(tensors)
    net.load_state_dict(state, strict=True)
    net.eval()
    return net, meta
