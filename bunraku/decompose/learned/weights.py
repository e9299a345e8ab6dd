"""Saving and loading the segmentation network with its metadata (safetensors).

Loading checks that every stored tensor is used and every model tensor is loaded with
the right shape; a mismatch is one line, never a silently half-loaded model."""

from __future__ import annotations

import json
from pathlib import Path

from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from bunraku.decompose.learned.net import SegNet
from bunraku.errors import UserError

WEIGHTS_NAME = "segnet.safetensors"


def save_weights(net: SegNet, meta: dict, path: Path) -> None:
    """``meta``: JSON-serialisable (labels, input size, draw-order table, provenance)."""
    arch = {"n_labels": net.n_labels, "in_channels": net.in_channels, "widths": list(net.widths)}
    tensors = {k: v.detach().contiguous() for k, v in net.state_dict().items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata={"arch": json.dumps(arch), "meta": json.dumps(meta)})
    tmp.replace(path)


def load_weights(path: Path) -> tuple[SegNet, dict]:
    """(network in eval mode, meta)."""
    try:
        with safe_open(str(path), "pt") as f:
            header = f.metadata() or {}
        arch, meta = json.loads(header["arch"]), json.loads(header["meta"])
        tensors = load_file(str(path))
    except (OSError, KeyError, ValueError, SafetensorError) as e:
        raise UserError(f"{path}: not a decomposer weights file ({type(e).__name__}: {e})") from None
    net = SegNet(arch["n_labels"], arch["in_channels"], tuple(arch["widths"]))
    want = net.state_dict()
    missing = sorted(set(want) - set(tensors))
    unused = sorted(set(tensors) - set(want))
    bad = sorted(k for k in set(want) & set(tensors) if want[k].shape != tensors[k].shape)
    if missing or unused or bad:
        raise UserError(f"{path}: weights do not fit the network (missing {missing[:3]}, "
                        f"unused {unused[:3]}, wrong shape {bad[:3]})")
    net.load_state_dict(tensors, strict=True)
    net.eval()
    return net, meta
