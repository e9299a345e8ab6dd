"""`make demo`: the main job on the built-in example, outputs under ``out/``.

Renders the example rig's paper-style 24-frame loops (face and body Angle X), a contact
sheet of key poses, and prints where everything went.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bunraku.example import example_bundle_path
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


def main() -> int:
    from tqdm import tqdm

    OUT.mkdir(exist_ok=True)
    rig = load(example_bundle_path())
    written = []
    for pid in ("ParamAngleX", "ParamBodyAngleX"):
        frames = render_frames(rig, loop_values(rig, pid, 24), size=512,
                               progress=lambda it, pid=pid: tqdm(it, desc=f"loop {pid}", unit="frame"))
        written.append(write_animation(frames, OUT / f"example-{pid}.mp4", fps=24, background=(240, 240, 245)))
    r = Renderer(rig, 384)
    try:
        sheet = np.concatenate([r.render(v, (240, 240, 245)) for v in SHEET_POSES], axis=1)
    finally:
        r.release()
    written.append(write_png(sheet, OUT / "example-poses.png"))
    for p in written:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
