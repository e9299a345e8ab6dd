"""pose() throughput: compiled Poser vs a straightforward per-track loop (the baseline,
measured in the same run), on the example and on a 100-layer x 24-parameter rig."""

from __future__ import annotations

import numpy as np
from _util import median_time

from bunraku.example import build_example_rig
from bunraku.rig import Poser
from bunraku.rig.parameters import VOCAB_24
from bunraku.testing import disc_rig as synthetic_rig


def naive_pose(rig, values):
    verts = {l.id: l.mesh.vertices.astype(np.float64).copy() for l in rig.layers}
    for t in rig.tracks:
        v = values.get(t.parameter, rig.parameter(t.parameter).default)
        k = t.keys.astype(np.float64)
        v = min(max(v, k[0]), k[-1])
        i = min(max(int(np.searchsorted(k, v, side="right")) - 1, 0), max(k.size - 2, 0))
        tt = 0.0 if k.size == 1 else (v - k[i]) / (k[i + 1] - k[i])
        verts[t.layer] += (1 - tt) * t.offsets[i] + tt * t.offsets[min(i + 1, k.size - 1)]
    return verts


def main() -> None:
    rng = np.random.default_rng(0)
    for name, rig in (("example (25 layers, 8 params)", build_example_rig()),
                      ("synthetic (100 layers x 64 v, 24 params)", synthetic_rig(100, 8, VOCAB_24))):
        poser = Poser(rig)
        vals = [{p.id: float(rng.uniform(p.min, p.max)) for p in rig.parameters} for _ in range(50)]
        for v in vals[:3]:  # the two agree
            a, b = poser(v), naive_pose(rig, v)
            assert all(np.allclose(a.vertices[i], b[l.id]) for i, l in enumerate(rig.layers))
        t_fast = median_time(lambda: [poser(v) for v in vals]) / len(vals)
        t_naive = median_time(lambda: [naive_pose(rig, v) for v in vals]) / len(vals)
        nv = sum(l.mesh.vertex_count for l in rig.layers)
        print(f"pose() {name}: {nv} vertices, {len(rig.tracks)} tracks: {t_fast * 1e3:.3f} ms/pose "
              f"({1 / t_fast:.0f} poses/s); per-track loop baseline {t_naive * 1e3:.3f} ms; "
              f"speed-up x{t_naive / t_fast:.1f}")


if __name__ == "__main__":
    main()
