"""Cubism 3+ models (``.model3.json`` + ``.moc3``, moc versions 1-6) through the official
Cubism Core (``bunraku.cubism.core``, a ctypes binding into live2d-py's extension).

Frames: vertices in source canvas pixels (the Core's canvas, x right, y down), UVs in
atlas image space with v down; both converted by the binding. The Core does not apply
``pose3.json``; :class:`Cubism3Model` does the framework's reset (first part of every
group and its links at opacity 1, the rest 0) before every update.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bunraku.corpus.source import (
    SourceDrawable,
    SourceError,
    SourceModel,
    SourceParameter,
    SourcePart,
    State,
    pose_groups,
    pose_reset,
    read_json,
    resolve_file,
)


def is_cubism3_json(doc: dict) -> bool:
    refs = doc.get("FileReferences")
    return isinstance(refs, dict) and isinstance(refs.get("Moc"), str)


def _blend(mode: int, raw: int) -> str:
    """Our blend name: the constant-flag modes of moc3 1-5, else the Cubism 5.3 blend
    value as ``cubism5.3:<raw>`` (colour type in the low byte, alpha type above), which
    the importer keeps as meta but draws as normal."""
    if mode:
        return {1: "additive", 2: "multiply"}[mode]
    return f"cubism5.3:{raw}" if raw else "normal"


def _names(doc: dict, key: str) -> dict[str, str]:
    return {
        e["Id"]: e.get("Name", "")
        for e in doc.get(key) or []
        if isinstance(e, dict) and isinstance(e.get("Id"), str)
    }


class Cubism3Model(SourceModel):
    """A Cubism 3+ model revived in the official Core."""

    def __init__(self, model_json: Path):
        from bunraku.cubism.core import CoreError, CubismModel

        model_json = Path(model_json)
        doc = read_json(model_json)
        if not is_cubism3_json(doc):
            raise SourceError(f"{model_json}: not a model3.json (no FileReferences.Moc)")
        refs = doc["FileReferences"]
        base = model_json.parent
        moc_path = resolve_file(base, refs["Moc"], "moc3 file", model_json)
        textures = [resolve_file(base, t, "texture", model_json) for t in refs.get("Textures") or []]
        if not textures:
            raise SourceError(f"{model_json}: lists no textures")
        data = moc_path.read_bytes()
        if len(data) < 64 or data[:4] != b"MOC3":
            raise SourceError(f"{moc_path}: not a .moc3 file (no MOC3 magic)")
        try:
            core = CubismModel.from_moc3_bytes(data)
        except CoreError as e:
            raise SourceError(f"{moc_path}: {e} (unknown version or truncated file)") from None
        self._core = core

        notes: list[str] = []
        cdi: dict = {}
        if isinstance(refs.get("DisplayInfo"), str):
            try:
                cdi = read_json(resolve_file(base, refs["DisplayInfo"], "display info", model_json))
            except SourceError as e:
                notes.append(f"display info not read: {e}")
        pnames, partnames = _names(cdi, "Parameters"), _names(cdi, "Parts")

        params = [
            SourceParameter(
                pid,
                float(core.parameter_min[i]),
                float(core.parameter_default[i]),
                float(core.parameter_max[i]),
                name=pnames.get(pid, ""),
                keys=np.unique(np.asarray(core.parameter_keys[i], np.float64)),
            )
            for i, pid in enumerate(core.parameter_ids)
        ]
        parts = [
            SourcePart(
                pid,
                partnames.get(pid, ""),
                core.part_ids[int(core.part_parent_indices[i])] if core.part_parent_indices[i] >= 0 else "",
            )
            for i, pid in enumerate(core.part_ids)
        ]
        self._pose: dict[int, float] = {}
        if isinstance(refs.get("Pose"), str):
            try:
                pose_path = resolve_file(base, refs["Pose"], "pose file", model_json)
                groups = pose_groups(read_json(pose_path), "Groups", "Id", "Link")
                index = {p: i for i, p in enumerate(core.part_ids)}
                self._pose = {index[p]: v for p, v in pose_reset(groups).items() if p in index}
                notes.append(f"pose {pose_path.name} applied")
            except SourceError as e:
                notes.append(f"pose not applied: {e}")
        self._rest_part_opacity = core.part_opacities

        ds = core.drawables()
        drawables = []
        for d in ds:
            drawables.append(
                SourceDrawable(
                    index=d.index,
                    id=d.id,
                    texture=d.texture_index,
                    uvs=d.uvs.copy(),
                    triangles=d.indices.astype(np.int32),
                    part=core.part_ids[d.parent_part_index] if d.parent_part_index >= 0 else "",
                    masks=list(d.masks),
                    inverted_mask=d.inverted_mask,
                    blend=_blend(d.blend_mode, d.blend_mode_raw),
                )
            )
        motions = []
        for group in (refs.get("Motions") or {}).values():
            for mo in group or []:
                f = mo.get("File") if isinstance(mo, dict) else None
                if isinstance(f, str) and (base / f).is_file():
                    motions.append(base / f)
        hit = {
            h["Id"] for h in doc.get("HitAreas") or [] if isinstance(h, dict) and isinstance(h.get("Id"), str)
        }
        ci = core.canvas_info
        super().__init__(
            path=model_json,
            format="cubism3",
            version=str(core.moc_version),
            canvas=(float(ci.size[0]), float(ci.size[1])),
            parameters=params,
            parts=parts,
            drawables=drawables,
            textures=textures,
            hit_areas=hit,
            motions=sorted(set(motions)),
            notes=notes,
        )

    def _state(self, values: dict[str, float]) -> State:
        core = self._core
        core.set_parameters(values)
        if self._pose:
            core.set_part_opacities(self._pose)
        core.update()
        ds = core.drawables()
        verts = [d.vertices for d in ds]
        opacity = np.array([d.opacity for d in ds], np.float64)
        order = np.array([d.render_order for d in ds], np.float64)
        visible = np.array([d.visible for d in ds], bool)
        return State(verts, np.clip(opacity, 0.0, 1.0), order, visible)
