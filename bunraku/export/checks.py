"""Checks every exporter makes before it writes anything."""

from __future__ import annotations

from bunraku.errors import UserError
from bunraku.rig.model import Rig

#: The most vertices 16-bit triangle indices can address (moc3 and Inochi2D both use them).
MAX_U16_VERTICES = 65535


def require_layers(rig: Rig) -> None:
    if not rig.layers:
        raise UserError("rig: has no layers; there is nothing to export")


def require_u16_meshes(rig: Rig, limit_name: str) -> None:
    """Every layer mesh must be addressable by 16-bit indices; ``limit_name`` says whose
    limit it is in the message ("the moc3 limit", "Inochi2D's limit")."""
    require_layers(rig)
    for l in rig.layers:
        if l.mesh.vertex_count > MAX_U16_VERTICES:
            raise UserError(
                f"layer {l.id!r}: {l.mesh.vertex_count} vertices exceed {limit_name} of "
                f"{MAX_U16_VERTICES} (16-bit indices)"
            )
