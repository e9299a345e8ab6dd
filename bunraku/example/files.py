"""The example's files shipped in the package: a layered PSD, its flattened PNG and the
rigged bundle. ``python -m bunraku.example.files`` regenerates them (deterministically)."""

from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

import numpy as np
from PIL import Image

from bunraku.example.character import HEIGHT, WIDTH
from bunraku.export.psd import export_psd
from bunraku.rig import save
from bunraku.rig.model import Rig

DATA = "data"


def _data_dir() -> Path:
    return Path(str(resources.files("bunraku.example").joinpath(DATA)))


def example_psd_path() -> Path:
    """The example as a layered PSD (RGBA, groups Head / Head/Eye L|R / Body)."""
    return _data_dir() / "example.psd"


def example_flat_png_path() -> Path:
    """The example flattened to one RGBA PNG (the input of the flat-image pipeline)."""
    return _data_dir() / "example.png"


def example_bundle_path() -> Path:
    """The example's hand-authored 8-parameter rig as a .bunraku bundle."""
    return _data_dir() / "example.bunraku"


def flatten(rig: Rig) -> np.ndarray:
    """Straight-alpha 'over' of every layer at rest, back to front: (H, W, 4) uint8."""
    acc = np.zeros((HEIGHT, WIDTH, 4), np.float64)
    for l in rig.layers:
        x, y, w, h = l.box
        t = l.texture.astype(np.float64) / 255.0
        pre = np.concatenate([t[..., :3] * t[..., 3:4], t[..., 3:4]], -1)
        region = acc[y : y + h, x : x + w]
        region[:] = pre + (1.0 - pre[..., 3:4]) * region
    a = acc[..., 3:4]
    rgb = np.where(a > 0, acc[..., :3] / np.maximum(a, 1e-12), 0)
    return np.clip(np.rint(np.concatenate([rgb, a], -1) * 255), 0, 255).astype(np.uint8)


def write_example_files(dest: Path | None = None) -> Path:
    from bunraku.example.rig import build_example_rig

    dest = Path(dest) if dest else _data_dir()
    dest.mkdir(parents=True, exist_ok=True)
    rig = build_example_rig()
    save(rig, dest / "example.bunraku", overwrite=True)
    export_psd(rig, dest / "example.psd", force=True)
    Image.fromarray(flatten(rig)).save(dest / "example.png", format="PNG")
    return dest


if __name__ == "__main__":
    print(write_example_files(Path(sys.argv[1]) if len(sys.argv) > 1 else None))
