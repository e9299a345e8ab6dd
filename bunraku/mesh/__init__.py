"""Per-layer meshes: the content-conforming mesh built from alpha (paper §3.4), its
coverage figures, the quad-grid baseline, the artist-mesh extension and displacement
transfer between two meshes of one layer. See docs/mesh.md.

Names are imported on first use (PEP 562), so importing one submodule does not load
the rest (``bunraku --help`` stays free of SciPy, OpenCV and OpenGL)."""

from __future__ import annotations

import importlib

_HOME = {
    "EmptyLayerWarning": "bunraku.mesh.alpha",
    "MeshResult": "bunraku.mesh.alpha",
    "layer_mesh": "bunraku.mesh.alpha",
    "mesh_from_alpha": "bunraku.mesh.alpha",
    "coverage": "bunraku.mesh.coverage",
    "footprint": "bunraku.mesh.coverage",
    "mesh_stats": "bunraku.mesh.coverage",
    "extend_artist_mesh": "bunraku.mesh.extend",
    "grid_mesh": "bunraku.mesh.grid",
    "transfer_displacements": "bunraku.mesh.transfer",
}
__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
