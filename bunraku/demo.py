"""`make demo`: the main job on the built-in example, outputs under ``out/``.

1. The main job (``bunraku.pipeline``, what ``bunraku rig`` runs) on the example's layered PSD: mesh every layer from its alpha, predict
   the 8-parameter keypose tracks with the shipped Stage 2 checkpoint, write the bundle
   and a preview loop.
2. The same on the example flattened to one PNG: Stage 1 (the CPU decomposer)
   first, then the same.
3. The hand-authored example rig's paper-style 24-frame face and body Angle X loops and a
   contact sheet of key poses, for comparison.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bunraku.example import example_bundle_path, example_flat_png_path, example_psd_path
from bunraku.pipeline import animate_to_bundle, write_preview
from bunraku.render import Renderer, loop_values, render_frames, write_animation, write_png
from bunraku.rig import load

OUT = Path("out")
SHEET_POSES = [
    {},
    {"ParamAngleX": 30},
    {"ParamAngleX": -30, "ParamAngleY": 30},
    {"ParamAngleZ": 30, "ParamMouthOpenY": 1},
    {"ParamBodyAngleZ": -10, "ParamEyeLOpen": 0, "ParamEyeROpen": 0},
]
BG = (240, 240, 245)


def _sheet(bundle: Path, out: Path) -> Path:
    r = Renderer(load(bundle), 384)
    try:
        return write_png(np.concatenate([r.render(v, BG) for v in SHEET_POSES], axis=1), out)
    finally:
        r.release()


def main() -> int:
    from tqdm import tqdm

    OUT.mkdir(exist_ok=True)
    written = []
    for name, src in (("psd", example_psd_path()), ("flat", example_flat_png_path())):
        bundle, preview = OUT / f"example-{name}.bunraku", OUT / f"example-{name}-preview.mp4"
        rig, notes = animate_to_bundle(src, bundle, force=True)
        for n in notes:
            print(f"note: {n}")
        write_preview(rig, preview, overwrite=True, progress=lambda it, name=name: tqdm(it, desc=f"preview {name}", unit="frame"))
        written += [bundle, preview, _sheet(bundle, OUT / f"example-{name}-poses.png")]

    rig = load(example_bundle_path())
    for pid in ("ParamAngleX", "ParamBodyAngleX"):
        frames = render_frames(rig, loop_values(rig, pid, 24), size=512,
                               progress=lambda it, pid=pid: tqdm(it, desc=f"hand-rigged loop {pid}", unit="frame"))
        written.append(write_animation(frames, OUT / f"example-hand-rigged-{pid}.mp4", fps=24, background=BG))
    written.append(_sheet(example_bundle_path(), OUT / "example-hand-rigged-poses.png"))
    print()
    for p in written:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
