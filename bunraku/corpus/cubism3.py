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
    MissingFile,
    SourceDrawable,
    SourceError,
    SourceModel,
    SourceParameter,
    SourcePart,
    State,
    expect,
    hit_ids,
    model_path,
    motion_files,
    optional_list,
    pose_groups,
    pose_reset,
    read_json,
    read_moc,
    resolve_file,
)

#: FileReferences fields naming one file that the importer does not read; they are
#: still checked to stay inside the model's folder.
_OTHER_FILES = ("Physics", "UserData")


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


def _names(doc: dict, key: str, path: Path) -> dict[str, str]:
    """``{Id: Name}`` of a cdi3.json list (``Parameters``, ``Parts``); entries without a
    string Id are skipped, a list or name of the wrong type is a SourceError."""
    out = {}
    for i, e in enumerate(optional_list(doc, key, f"{path}: ")):
        expect(e, dict, f"{path}: {key}[{i}]")
        if isinstance(e.get("Id"), str):
            name = e.get("Name")
            out[e["Id"]] = "" if name is None else expect(name, str, f"{path}: {key}[{i}].Name")
    return out


def _check_other_files(refs: dict, base: Path, model_json: Path) -> None:
    """Refuse a model whose unread file fields (physics, user data, expressions) point
    outside its folder or are not file names."""
    for key in _OTHER_FILES:
        if refs.get(key) not in (None, ""):
            model_path(base, refs[key], f"FileReferences.{key}", model_json)
    for i, e in enumerate(optional_list(refs, "Expressions", f"{model_json}: FileReferences.")):
        expect(e, dict, f"{model_json}: FileReferences.Expressions[{i}]")
        model_path(base, e.get("File"), f"FileReferences.Expressions[{i}].File", model_json)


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
        moc_path = resolve_file(base, refs["Moc"], "moc3 file", model_json, "FileReferences.Moc")
        textures = [
            resolve_file(base, t, "texture", model_json, f"FileReferences.Textures[{i}]")
            for i, t in enumerate(optional_list(refs, "Textures", f"{model_json}: FileReferences."))
        ]
        if not textures:
            raise SourceError(f"{model_json}: lists no textures")
        _check_other_files(refs, base, model_json)
        notes: list[str] = []
        motions = motion_files(refs.get("Motions"), "FileReferences.Motions", "File", "Sound", base, model_json,
                               notes)
        hit = hit_ids(doc, "HitAreas", "Id", model_json)
        data = read_moc(moc_path)
        if len(data) < 64 or data[:4] != b"MOC3":
            raise SourceError(f"{moc_path}: not a .moc3 file (no MOC3 magic)")
        try:
            core = CubismModel.from_moc3_bytes(data)
        except CoreError as e:
            raise SourceError(f"{moc_path}: {e} (unknown version or truncated file)") from None
        self._core = core

        cdi: dict = {}
        cdi_path = None
        if refs.get("DisplayInfo") not in (None, ""):
            try:
                cdi_path = resolve_file(base, refs["DisplayInfo"], "display info", model_json,
                                        "FileReferences.DisplayInfo")
                cdi = read_json(cdi_path)
            except MissingFile as e:
                notes.append(f"display info not read: {e}")
        pnames = _names(cdi, "Parameters", cdi_path)
        partnames = _names(cdi, "Parts", cdi_path)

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
        if refs.get("Pose") not in (None, ""):
            try:
                pose_path = resolve_file(base, refs["Pose"], "pose file", model_json, "FileReferences.Pose")
            except MissingFile as e:
                notes.append(f"pose not applied: {e}")
            else:
                groups = pose_groups(read_json(pose_path), "Groups", "Id", "Link", pose_path)
                index = {p: i for i, p in enumerate(core.part_ids)}
                self._pose = {index[p]: v for p, v in pose_reset(groups).items() if p in index}
                notes.append(f"pose {pose_path.name} applied")
        self._rest_part_opacity = core.part_opacities

        try:
            ds = core.drawables()
        except CoreError as e:
            raise SourceError(f"{moc_path}: truncated or corrupt moc ({e})") from None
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
