"""mesh_from_alpha time per layer at the paper's budget (110), target <= 1.5 ms (median).

Baselines measured in the same run on the same layers: Qhull's Delaunay alone on the
mesh's own vertices (the floor: the paper's mesh cannot be cheaper than its
triangulation) and the quad grid at the same vertex count (the paper's comparison mesh).
Layers: the built-in example's, and layers cut from the Cubism sample models when
../shared/data is present (see measure_mesh_coverage.py).
"""

from __future__ import annotations

import resource
import statistics

import cv2
import numpy as np
from _util import median_time
from scipy.spatial import Delaunay

from bunraku.example import build_example_rig
from bunraku.mesh import grid_mesh, mesh_from_alpha

BUDGET = 110


def layer_sets():
    ex = [np.ascontiguousarray(l.texture[:, :, 3]) for l in build_example_rig().layers]
    yield "example", ex
    import measure_mesh_coverage as mc
    if mc.SAMPLES.is_dir():
        cut = mc.load_layers(models=30, per_model=10)
        yield f"Cubism samples ({len(cut)} layers)", [np.ascontiguousarray(c[1][:, :, 3]) for c in cut]


def main() -> None:
    print(f"mesh_from_alpha at budget {BUDGET}, medians of 7 runs per layer")
    for name, alphas in layer_sets():
        ours, qhull, grid = [], [], []
        for a in alphas:
            m = mesh_from_alpha(a, budget=BUDGET)
            if m.vertex_count < 3:
                continue
            ours.append(median_time(lambda: mesh_from_alpha(a, budget=BUDGET)))
            qhull.append(median_time(lambda: Delaunay(m.vertices_px)))
            grid.append(median_time(lambda: grid_mesh(a, m.vertex_count)))
        o, q, g = (1000 * statistics.median(x) for x in (ours, qhull, grid))
        sizes = [max(a.shape) for a in alphas]
        print(f"{name}: {len(ours)} layers, longest side median {statistics.median(sizes):.0f} px")
        print(f"  ours   {o:.3f} ms/layer (median; target <= 1.5 ms: {o / 1.5:.2f}x of it)")
        print(f"  Qhull alone on the same vertices {q:.3f} ms -> ours is {o / q:.1f}x")
        print(f"  quad grid at the same count      {g:.3f} ms -> ours is {o / g:.1f}x")
    huge_layer()


def huge_layer() -> None:
    """An 8192^2 layer: time and peak memory stay bounded (the mask is max-pooled to
    1024 px before dilation and contours)."""
    n = 8192
    a = np.zeros((n, n), np.uint8)
    cv2.ellipse(a, (4000, 4200), (3000, 2500), 20, 0, 360, 255, -1, cv2.LINE_AA)
    small = np.ascontiguousarray(a[::8, ::8])
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = median_time(lambda: mesh_from_alpha(a, budget=BUDGET), repeat=3)
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ts = median_time(lambda: mesh_from_alpha(small, budget=BUDGET))
    print(f"8192^2 layer: {1000 * t:.1f} ms (the same shape at 1024^2: {1000 * ts:.1f} ms, "
          f"{t / ts:.1f}x); peak RSS grew {(rss1 - rss0) / 1024:.0f} MiB over the 64 MiB alpha")


if __name__ == "__main__":
    main()
