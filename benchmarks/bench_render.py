"""Offline render speed: a 40-layer x ~100-triangle rig at 512^2 (2x supersampled,
trilinear mipmaps). Target >= 25 frames/s on 2 cores. Baseline in the same run: the
NumPy reference rasterizer on the same frame."""

from __future__ import annotations

import time

from _util import median_time

from bunraku.render import Renderer
from bunraku.render.reference import render_reference
from bunraku.testing import disc_rig as synthetic_rig

TARGET_FPS = 25.0


def main() -> None:
    rig = synthetic_rig(40, 8)
    ntri = sum(l.mesh.triangle_count for l in rig.layers)
    r = Renderer(rig, 512)
    poses = [{"ParamAngleX": a} for a in (-30, -10, 10, 30)]
    t_gl = median_time(lambda: [r.render(v) for v in poses], repeat=7) / len(poses)
    r.release()
    t0 = time.perf_counter()
    render_reference(rig, poses[0], size=512)
    t_ref = time.perf_counter() - t0
    print(f"render 40 layers / {ntri} triangles at 512^2 (2x SSAA): {t_gl * 1e3:.1f} ms/frame = "
          f"{1 / t_gl:.1f} fps (target {TARGET_FPS:.0f} fps: x{(1 / t_gl) / TARGET_FPS:.2f}); "
          f"NumPy reference {t_ref * 1e3:.0f} ms/frame (GL x{t_ref / t_gl:.0f} faster)")


if __name__ == "__main__":
    main()
