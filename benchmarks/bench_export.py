"""Export speed and size. Cubism: the exporter's structure (warp chains, docs/export.md)
against the plain full-grid structure (every moving parameter bound on the art mesh),
both measured in this run, on the example and on a 60-layer, 8-parameter synthetic
character; also Inochi2D and PSD export times against saving the rig bundle."""

from __future__ import annotations

import io

from _util import median_time

from bunraku.example import example_bundle_path
from bunraku.export import atlas
from bunraku.export.inochi2d import inp_bytes
from bunraku.export.moc3 import build_moc3
from bunraku.export.plan import plan
from bunraku.export.psd import build_psd
from bunraku.rig import load
from bunraku.rig.bundle import rig_to_files
from bunraku.testing import synthetic_character


def cubism_moc(rig, full_grid: bool) -> bytes:
    at = atlas.pack(rig)
    return build_moc3(rig, [a for a, _, _ in at.placement], at.uvs(rig), plan(rig, full_grid=full_grid))


def main() -> None:
    rigs = {
        "example (25 layers)": load(example_bundle_path()),
        "synthetic 60 layers x 8 params, 169 vertices/layer": synthetic_character(60, (12, 12)),
        "synthetic 60 layers x 8 params, 289 vertices/layer": synthetic_character(60, (16, 16)),
    }
    print(f"{'rig':52s} {'structure':10s} {'moc3 MB':>8s} {'export s':>9s}")
    for name, rig in rigs.items():
        ours = len(cubism_moc(rig, False))
        t_ours = median_time(lambda: cubism_moc(rig, False), repeat=3)
        full = len(cubism_moc(rig, True))
        t_full = median_time(lambda: cubism_moc(rig, True), repeat=3)
        print(f"{name:52s} {'warps':10s} {ours / 1e6:8.2f} {t_ours:9.3f}")
        print(f"{'':52s} {'full grid':10s} {full / 1e6:8.2f} {t_full:9.3f}")
        print(f"{'':52s} size ratio warps/full grid = {ours / full:.3f}, time ratio = {t_ours / t_full:.2f}")
    rig = rigs["example (25 layers)"]
    t_bundle = median_time(lambda: rig_to_files(rig), repeat=3)
    t_inp = median_time(lambda: inp_bytes(rig), repeat=3)
    t_psd = median_time(lambda: build_psd(rig).save(io.BytesIO()), repeat=3)
    print(f"example: bundle save {t_bundle:.3f} s (baseline); .inp {t_inp:.3f} s "
          f"({t_inp / t_bundle:.2f}x); .psd {t_psd:.3f} s ({t_psd / t_bundle:.2f}x)")


if __name__ == "__main__":
    main()
