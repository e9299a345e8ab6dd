"""Export a Rig as a Cubism 3 model folder that VTube Studio and the Cubism SDKs load.

Files (``NAME`` = the model name):

* ``NAME.moc3`` — format version 1, the exact structure of :mod:`bunraku.export.plan`,
  checked by :func:`bunraku.export.validate.validate_moc3` and the official Core;
* ``NAME.SIZE/texture_NN.png`` — the atlases (:mod:`bunraku.export.atlas`);
* ``NAME.model3.json`` — with ``Groups`` EyeBlink (ParamEyeLOpen, ParamEyeROpen) and
  LipSync (ParamMouthOpenY), the ids VTube Studio's auto-setup keys on;
* ``NAME.cdi3.json`` — display names of parameters and parts;
* ``NAME.physics3.json`` — a pendulum per hair parameter (ParamHairFront/Side/Back) that
  has tracks, driven by the head and body angles;
* ``motions/NAME.idle.motion3.json`` — a 4 s loop: breathing and one blink.

The schemas are Live2D's published CubismSpecs (``FileFormats/*.md``).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bunraku.export import atlas as atlas_mod
from bunraku.export.moc3 import build_moc3, check_rig, moc_ids
from bunraku.export.plan import plan
from bunraku.export.validate import validate_moc3
from bunraku.fsio import write_tree
from bunraku.rig.bundle import encode_png
from bunraku.rig.model import Rig
from bunraku.rig.parameters import CUBISM2_ALIASES, STANDARD

HAIR = ("ParamHairFront", "ParamHairSide", "ParamHairBack")
#: Physics inputs (id, weight %, type) in the usual Live2D arrangement: head and body sway.
HAIR_INPUTS = (("ParamAngleX", 60, "X"), ("ParamAngleZ", 60, "Angle"),
               ("ParamBodyAngleX", 40, "X"), ("ParamBodyAngleZ", 40, "Angle"))
#: Pendulum length (physics units) per hair parameter: longer hair swings slower.
HAIR_LENGTH = {"ParamHairFront": 3.0, "ParamHairSide": 5.0, "ParamHairBack": 8.0}
IDLE_SECONDS = 4.0
IDLE_FPS = 30.0


@dataclass
class CubismExport:
    """What was written: paths relative to the output folder, and the moc3 structure."""

    files: dict[str, int]  # relative path -> bytes
    moc3: str
    model3: str
    warnings: list[str]


def model_name(text: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")
    return name or "model"


def unknown_parameter_warnings(rig: Rig) -> list[str]:
    """One warning listing parameter ids that are not Live2D standard ids (exported
    as they are; VTube Studio's auto-setup will not map them)."""
    odd = [p.id for p in rig.parameters if p.id not in STANDARD]
    if not odd:
        return []
    hints = [f"{p} (Cubism 3 id: {CUBISM2_ALIASES[p]})" for p in odd if p in CUBISM2_ALIASES]
    msg = (f"{len(odd)} parameter id(s) are not Live2D standard ids and are exported as they are: "
           f"{', '.join(odd)}")
    if hints:
        msg += f"; Cubism 2 style ids: {', '.join(hints)}"
    return [msg]


def _params(rig: Rig) -> set[str]:
    return {p.id for p in rig.parameters}


def model3_json(rig: Rig, name: str, textures: list[str], physics: bool) -> dict:
    have = _params(rig)
    refs: dict = {
        "Moc": f"{name}.moc3",
        "Textures": textures,
        "DisplayInfo": f"{name}.cdi3.json",
        "Motions": {"Idle": [{"File": f"motions/{name}.idle.motion3.json",
                              "FadeInTime": 0.5, "FadeOutTime": 0.5}]},
    }
    if physics:
        refs["Physics"] = f"{name}.physics3.json"
    return {
        "Version": 3,
        "FileReferences": refs,
        "Groups": [
            {"Target": "Parameter", "Name": "EyeBlink",
             "Ids": [p for p in ("ParamEyeLOpen", "ParamEyeROpen") if p in have]},
            {"Target": "Parameter", "Name": "LipSync",
             "Ids": [p for p in ("ParamMouthOpenY",) if p in have]},
        ],
        "HitAreas": [],
    }


def cdi3_json(rig: Rig) -> dict:
    ids = moc_ids(rig)
    return {
        "Version": 3,
        "Parameters": [{"Id": p.id, "GroupId": "", "Name": p.name or p.id} for p in rig.parameters],
        "ParameterGroups": [],
        "Parts": [{"Id": pid, "Name": n} for pid, n in zip(ids.parts, ids.part_names)],
    }


def physics3_json(rig: Rig) -> dict | None:
    """Pendulum hair sway, or None when no hair parameter has tracks."""
    moved = {t.parameter for t in rig.tracks}
    have = _params(rig)
    settings, names = [], []
    for hp in HAIR:
        if hp not in moved:
            continue
        inputs = [{"Source": {"Target": "Parameter", "Id": pid}, "Weight": w, "Type": ty,
                   "Reflect": False} for pid, w, ty in HAIR_INPUTS if pid in have]
        if not inputs:
            continue
        length = HAIR_LENGTH[hp]
        sid = f"PhysicsSetting{len(settings) + 1}"
        p = rig.parameter(hp)
        settings.append({
            "Id": sid,
            "Input": inputs,
            "Output": [{"Destination": {"Target": "Parameter", "Id": hp}, "VertexIndex": 1,
                        "Scale": float(max(abs(p.min), abs(p.max))) * 1.5, "Weight": 100,
                        "Type": "Angle", "Reflect": False}],
            "Vertices": [
                {"Position": {"X": 0, "Y": 0}, "Mobility": 1, "Delay": 1, "Acceleration": 1, "Radius": 0},
                {"Position": {"X": 0, "Y": length}, "Mobility": 0.95, "Delay": 0.9,
                 "Acceleration": 1.5, "Radius": length},
            ],
            "Normalization": {"Position": {"Minimum": -10, "Default": 0, "Maximum": 10},
                              "Angle": {"Minimum": -10, "Default": 0, "Maximum": 10}},
        })
        names.append({"Id": sid, "Name": hp.removeprefix("Param")})
    if not settings:
        return None
    return {
        "Version": 3,
        "Meta": {
            "PhysicsSettingCount": len(settings),
            "TotalInputCount": sum(len(s["Input"]) for s in settings),
            "TotalOutputCount": sum(len(s["Output"]) for s in settings),
            "VertexCount": sum(len(s["Vertices"]) for s in settings),
            "EffectiveForces": {"Gravity": {"X": 0, "Y": -1}, "Wind": {"X": 0, "Y": 0}},
            "PhysicsDictionary": names,
        },
        "PhysicsSettings": settings,
    }


def _linear_curve(pid: str, times: np.ndarray, values: np.ndarray) -> dict:
    seg: list[float] = [round(float(times[0]), 4), round(float(values[0]), 4)]
    for t, v in zip(times[1:], values[1:]):
        seg += [0, round(float(t), 4), round(float(v), 4)]  # 0 = linear segment
    return {"Target": "Parameter", "Id": pid, "Segments": seg}


def closed_value(p) -> float:
    """The value of an eye-open parameter at which the eye is shut: 0 where its range
    holds 0, else the end of the range nearest to 0."""
    return float(min(max(0.0, p.min), p.max))


def idle_motion3_json(rig: Rig) -> dict:
    """A seamless 4 s loop: breathing (ParamBreath, else a slight nod of ParamAngleY and
    ParamBodyAngleX), and one blink of both eyes at 2.5 s. The blink goes to the eye's
    shut value, 0 (``closed_value``), not to its minimum: several real rigs go on below 0
    (to -0.5), which over-closes the lids."""
    have = {p.id: p for p in rig.parameters}
    curves = []
    t = np.linspace(0.0, IDLE_SECONDS, 17)
    phase = np.sin(2 * math.pi * t / IDLE_SECONDS)
    if "ParamBreath" in have:
        p = have["ParamBreath"]
        curves.append(_linear_curve(p.id, t, p.min + (p.max - p.min) * 0.5 * (1 - np.cos(2 * math.pi * t / IDLE_SECONDS))))
    else:
        for pid, amp in (("ParamAngleY", 0.08), ("ParamBodyAngleX", 0.1)):
            if pid in have:
                p = have[pid]
                curves.append(_linear_curve(pid, t, np.clip(p.default + amp * (p.max - p.min) / 2 * phase, p.min, p.max)))
    for pid in ("ParamEyeLOpen", "ParamEyeROpen"):
        if pid in have:
            p = have[pid]
            bt = np.array([0.0, 2.4, 2.5, 2.6, 2.75, IDLE_SECONDS])
            shut = closed_value(p)
            bv = np.array([p.default, p.default, shut, shut, p.default, p.default])
            curves.append(_linear_curve(pid, bt, bv))
    segs = sum((len(c["Segments"]) - 2) // 3 for c in curves)
    return {
        "Version": 3,
        "Meta": {"Duration": IDLE_SECONDS, "Fps": IDLE_FPS, "Loop": True, "AreBeziersRestricted": True,
                 "CurveCount": len(curves), "TotalSegmentCount": segs,
                 "TotalPointCount": segs + len(curves), "UserDataCount": 0, "TotalUserDataSize": 0},
        "Curves": curves,
    }


def _json(obj: dict) -> bytes:
    return (json.dumps(obj, indent="\t", ensure_ascii=False) + "\n").encode("utf-8")


def cubism_files(rig: Rig, name: str, max_atlases: int = atlas_mod.MAX_ATLASES,
                 atlas_size: int = atlas_mod.MAX_ATLAS) -> tuple[dict[str, bytes], list[str]]:
    """{relative path: bytes} of the model folder, and the warnings to show. A rig the
    format cannot hold is refused (UserError) before anything is built. ``atlas_size``:
    the texture page side (``atlas.ATLAS_SIZES``)."""
    check_rig(rig)
    warnings = unknown_parameter_warnings(rig)
    at = atlas_mod.pack(rig, max_size=atlas_size, max_atlases=max_atlases)
    warnings += at.notes
    layer_tex = [a for a, _, _ in at.placement]
    moc = build_moc3(rig, layer_tex, at.uvs(rig), plan(rig))
    validate_moc3(moc, n_textures=len(at.images))
    files: dict[str, bytes] = {f"{name}.moc3": moc}
    textures = []
    for i, img in enumerate(at.images):
        rel = f"{name}.{img.shape[0]}/texture_{i:02d}.png"
        files[rel] = encode_png(img)
        textures.append(rel)
    physics = physics3_json(rig)
    files[f"{name}.model3.json"] = _json(model3_json(rig, name, textures, physics is not None))
    files[f"{name}.cdi3.json"] = _json(cdi3_json(rig))
    if physics is not None:
        files[f"{name}.physics3.json"] = _json(physics)
    files[f"motions/{name}.idle.motion3.json"] = _json(idle_motion3_json(rig))
    return files, warnings


def export_cubism(rig: Rig, out_dir: str | Path, name: str | None = None, force: bool = False,
                  max_atlases: int = atlas_mod.MAX_ATLASES, atlas_size: int = atlas_mod.MAX_ATLAS) -> CubismExport:
    """Write the model folder ``out_dir`` atomically (with ``force`` it replaces only a
    previous Cubism export: ``bunraku.fsio``);
    the returned ``warnings`` are for the caller to show."""
    out = Path(out_dir)
    name = model_name(name or out.name)
    files, warnings = cubism_files(rig, name, max_atlases, atlas_size)
    write_tree(files, out, overwrite=force, kind="cubism")
    return CubismExport({k: len(v) for k, v in files.items()}, f"{name}.moc3",
                        f"{name}.model3.json", warnings)
