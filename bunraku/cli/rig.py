"""``bunraku info`` and ``bunraku pose``."""

from __future__ import annotations

import json

import numpy as np

from bunraku.cli.args import add_set_option, load_bundle, parse_set
from bunraku.rig import Rig, pose
from bunraku.rig.bundle import texture_paths


def recorded_labels(rig: Rig) -> dict:
    """The well-formed entries of the bundle's ``meta.labels`` (``meta`` is free-form:
    anything else there is ignored, never trusted)."""
    labels = rig.meta.get("labels")
    if not isinstance(labels, dict):
        return {}
    return {k: v for k, v in labels.items()
            if isinstance(v, dict) and v.get("source") in ("name", "pixels", "both")
            and isinstance(v.get("confidence"), (int, float)) and not isinstance(v.get("confidence"), bool)}


def info_dict(rig: Rig, textures: list[str], labels: dict | None = None) -> dict:
    """The stable ``bunraku info --json`` shape (other tools rely on it). ``labels``:
    {layer id: {"source", "confidence", "pixels"}} (``bunraku.recognize.label_rig``);
    default: the bundle's own record of them, if any."""
    labels = labels if labels is not None else recorded_labels(rig)
    keys: dict[str, set] = {}
    for t in rig.tracks:
        keys.setdefault(t.parameter, set()).update(float(k) for k in t.keys)
    return {
        "canvas": {"width": rig.canvas.width, "height": rig.canvas.height},
        "parameters": [
            {"id": p.id, "name": p.name, "min": p.min, "default": p.default, "max": p.max,
             "keys": sorted(keys.get(p.id, ()))}
            for p in rig.parameters
        ],
        "layers": [
            {"id": l.id, "name": l.name, "class": l.cls, "part": l.part, "blend": l.blend,
             "opacity": l.opacity, "masks": list(l.masks), "mask_inverted": l.mask_inverted,
             "vertex_count": l.mesh.vertex_count, "triangle_count": l.mesh.triangle_count,
             "box": list(l.box), "texture": textures[i], "label": labels.get(l.id)}
            for i, l in enumerate(rig.layers)
        ],
        "tracks": len(rig.tracks),
        "meta": rig.meta,
    }


def _info(args) -> int:
    rig = load_bundle(args.bundle)
    labels = recorded_labels(rig)
    if not labels:
        # never labelled by `animate`: show what `animate --labels auto` would choose
        from bunraku.recognize import label_rig

        rig, _ = label_rig(rig, "auto")
        labels = rig.meta["labels"]
    d = info_dict(rig, texture_paths(args.bundle), labels)
    if args.json:
        print(json.dumps(d, indent=1, ensure_ascii=False, allow_nan=False))
        return 0
    c = d["canvas"]
    nv = sum(l["vertex_count"] for l in d["layers"])
    nt = sum(l["triangle_count"] for l in d["layers"])
    print(f"{args.bundle}: canvas {c['width']}x{c['height']}, {len(d['layers'])} layers, "
          f"{nv} vertices, {nt} triangles, {d['tracks']} tracks")
    print("parameters:")
    for p in d["parameters"]:
        ks = ", ".join(f"{k:g}" for k in p["keys"]) or "no tracks"
        print(f"  {p['id']:<20} [{p['min']:g}, {p['max']:g}] default {p['default']:g}; keys {ks}")
    print("layers (back to front; label: source, the pixels' confidence):")
    for l in d["layers"]:
        lab = l["label"] or {}
        src = f"{lab.get('source', '?')} {lab.get('confidence', 0):.2f}" if lab else "-"
        blend = "" if l["blend"] == "normal" else f"  {l['blend']}"
        if l["masks"]:
            blend += f"  {'outside' if l['mask_inverted'] else 'clipped by'} {', '.join(l['masks'])}"
        if l["opacity"] == 0:
            blend += "  hidden at rest"
        print(f"  {l['id']:<24} {l['class']:<22} {src:<12} {l['vertex_count']:>5} v {l['triangle_count']:>5} t  "
              f"box {l['box']}{blend}")
    return 0


def _pose(args) -> int:
    rig = load_bundle(args.bundle)
    p = pose(rig, parse_set(args.set))
    out = []
    for i in p.order:
        l = rig.layers[i]
        px = rig.canvas.to_pixels(p.vertices[i])
        out.append({"id": l.id, "opacity": float(p.opacity[i]),
                    "vertices": np.round(px, 4).tolist()})
    print(json.dumps({"layers": out}, allow_nan=False))
    return 0


def register(sub) -> None:
    p = sub.add_parser("info", help="describe a bundle", description="Describe a .bunraku bundle.")
    p.add_argument("bundle", help="a .bunraku bundle directory")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_info)

    p = sub.add_parser(
        "pose", help="print posed vertices", description="Print every layer's posed vertices "
        "in canvas pixels (y down), in draw order, as JSON.")
    p.add_argument("bundle", help="a .bunraku bundle directory")
    add_set_option(p)
    p.add_argument("--json", action="store_true", help="JSON output (the only format; kept for clarity)")
    p.set_defaults(func=_pose)
