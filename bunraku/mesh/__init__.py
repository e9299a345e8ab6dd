"""Per-layer meshes: the content-conforming mesh built from alpha (paper §3.4), its
coverage figures, the quad-grid baseline, the artist-mesh extension and displacement
transfer between two meshes of one layer. See docs/mesh.md."""

from bunraku.mesh.alpha import EmptyLayerWarning, MeshResult, layer_mesh, mesh_from_alpha
from bunraku.mesh.coverage import coverage, footprint, mesh_stats
from bunraku.mesh.extend import extend_artist_mesh
from bunraku.mesh.grid import grid_mesh
from bunraku.mesh.transfer import transfer_displacements

__all__ = [
    "EmptyLayerWarning", "MeshResult", "coverage", "extend_artist_mesh", "footprint",
    "grid_mesh", "layer_mesh", "mesh_from_alpha", "mesh_stats", "transfer_displacements",
]
