"""Stage 2 training packs: imported bundles -> a pack directory (``bunraku corpus pack``),
and the pack format read back by training and cross-validation.

A pack holds every character's rest meshes,
appearance features (computed once here, with the named encoder), and every
(parameter, keypose) record with the artist's displacement of every vertex. Each
character carries its same-character group, so splits keep all files of a character on
one side, and its licence category (``live2d-original`` or ``third-party``, after
``docs/corpus.md``, "Licences"), so a shipped model can be trained on originals only.

``--mesh generated`` replaces each layer's artist mesh by the mesh generated from alpha
(what inference sees) with the ground truth transferred onto it
(``generated_mesh_rig``). ``--augment mirror`` adds each character's
left-right mirror (``bunraku.corpus.augment``) as an extra, flagged character of the
same group.

Pack layout (a directory; every array ``.npy``, memory-mapped on load):
``manifest.json`` (version, encoder, mesh kind, parameter names, characters with their
group and counts), ``layer_*`` per layer, ``vertices`` / ``vertex_area`` per vertex,
``features`` (float16) per layer, ``rec_*`` per record, ``offsets`` (float32) with each
record holding its character's whole vertex set.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bunraku.animate.data import Character, Record, character_from_rig
from bunraku.corpus.characters import character_group, licence_category
from bunraku.errors import UserError
from bunraku.fsio import atomic_dir, check_output
from bunraku.geometry import starts
from bunraku.rig.taxonomy import SUBCLASS_IDS


def bundle_name(path: Path) -> str:
    """A unique character name for an imported bundle: its folder name without
    ``.bunraku`` (two imports of one model file stay apart)."""
    return path.name.removesuffix(".bunraku")


def bundle_group(path: Path, rig) -> str:
    """The same-character group of an imported bundle, from its source file's stem
    (``haru02.model.json`` -> ``haru``), else from the folder name without the importer's
    ``c2-`` / ``c3-`` prefix."""
    src = rig.meta.get("source")
    f = src.get("file") if isinstance(src, dict) else None
    if f:
        return character_group(Path(f).name.split(".")[0])
    name = bundle_name(path)
    for pre in ("c2-", "c3-"):
        name = name.removeprefix(pre)
    return character_group(name)


def find_bundles(paths: list[str]) -> list[Path]:
    """Bundles named directly or found one level below a named folder, sorted."""
    out = []
    for p in map(Path, paths):
        if (p / "rig.json").is_file():
            out.append(p)
        elif p.is_dir():
            out += sorted(q for q in p.iterdir() if (q / "rig.json").is_file())
        else:
            raise UserError(f"{p}: not a bundle or a folder of bundles")
    return sorted(set(out))


def generated_mesh_rig(rig, budget: int = 110, seed: int = 0):
    """The rig with every layer on its mesh generated from alpha (``budget`` vertices,
    the paper's 110) and every track's offsets transferred onto it from the artist mesh
    (``bunraku.mesh.transfer_displacements``, shared frame). Layers with no content above
    the mesh threshold are left out with their tracks."""
    import dataclasses

    from bunraku.mesh import layer_mesh, transfer_displacements
    from bunraku.rig.model import Track, prune_masks

    layers, new_mesh = [], {}
    for i, l in enumerate(rig.layers):
        m = layer_mesh(l.texture, l.box, rig.canvas, budget=budget, seed=seed + i)
        if m.vertex_count:
            layers.append(dataclasses.replace(l, mesh=m))
            new_mesh[l.id] = (l.mesh, m)
    tracks = []
    for t in rig.tracks:
        if t.layer not in new_mesh:
            continue
        src, dst = new_mesh[t.layer]
        off = transfer_displacements(src.vertices, src.triangles, t.offsets, dst.vertices)
        tracks.append(Track(t.layer, t.parameter, t.keys, off.astype(np.float32), t.opacity, t.draw_order))
    return dataclasses.replace(rig, layers=prune_masks(layers), tracks=tracks)


def mirrored(rig):
    from bunraku.corpus.augment import mirror

    return mirror(rig)


def pack_bundles(bundles: list[Path], out: Path, mesh: str = "artist", augment: list[str] | None = None,
                 only_original: bool = False, encoder: str | None = None, force: bool = False,
                 progress: bool = True, feature_cache: str | None = None) -> dict:
    """Write a pack at ``out`` from ``bundles``; returns its summary."""
    from bunraku.animate.appearance import DEFAULT_ENCODER, FeatureCache, get_encoder
    from bunraku.rig.bundle import load

    check_output(out, force, kind="pack")
    enc = get_encoder(encoder or DEFAULT_ENCODER)
    cache = FeatureCache(enc, feature_cache)
    chars, skipped = [], []
    for b in tqdm(bundles, desc="pack", unit="bundle", disable=not progress):
        rig = load(b)
        name = bundle_name(b)
        group = bundle_group(b, rig)
        if only_original and licence_category(group) != "live2d-original":
            skipped.append(name)
            continue
        variants = [("", rig)]
        for a in augment or []:
            if a == "mirror":
                variants.append(("mirror", mirrored(rig)))
            else:
                raise UserError(f"--augment {a}: unknown augmentation (known: mirror)")
        for tag, r in variants:
            if mesh == "generated":
                r = generated_mesh_rig(r)
            feats = cache.features([l.texture for l in r.layers])
            c = character_from_rig(r, name + (f"~{tag}" if tag else ""), feats)
            c.group, c.augmented = group, tag
            if c.records:
                chars.append(c)
    if not chars:
        raise UserError(f"{out}: no bundle gave any training record")
    with atomic_dir(out, force, kind="pack") as tmp:
        write_pack(tmp, chars, enc.spec, mesh, {c.name: licence_category(c.group) for c in chars})
    return {
        "characters": sum(1 for c in chars if not c.augmented),
        "augmented": sum(1 for c in chars if c.augmented),
        "groups": len({c.group for c in chars}),
        "records": sum(len(c.records) for c in chars),
        "layers": sum(c.n_layers for c in chars),
        "vertices": int(sum(len(c.vertices) for c in chars)),
        "skipped": skipped,
        "mean_vertices_per_layer": float(np.mean([np.diff(c.starts).mean() for c in chars])),
    }


# ----------------------------------------------------------------------------- the pack format

PACK_VERSION = 1


def write_pack(path: Path, characters: list[Character], encoder: str, mesh: str,
               licences: dict[str, str] | None = None) -> None:
    """Write ``characters`` as a pack directory at ``path`` (an empty folder, or none:
    the caller makes it atomic). ``licences``: {character name:
    licence category}, recorded per character."""
    path.mkdir(parents=True, exist_ok=True)
    params = sorted({r.param for c in characters for r in c.records})
    pidx = {p: i for i, p in enumerate(params)}
    cls_idx = {c: i for i, c in enumerate(SUBCLASS_IDS)}
    L = sum(c.n_layers for c in characters)
    V = sum(len(c.vertices) for c in characters)
    R = sum(len(c.records) for c in characters)
    A = characters[0].features.shape[1] if characters else 0
    layer_char = np.zeros(L, np.int32)
    layer_start = np.zeros(L, np.int64)
    layer_count = np.zeros(L, np.int32)
    layer_cls = np.zeros(L, np.int16)
    layer_center = np.zeros((L, 2), np.float32)
    feats = np.zeros((L, A), np.float16)
    verts = np.zeros((V, 2), np.float32)
    area = np.zeros(V, np.float32)
    rec_char = np.zeros(R, np.int32)
    rec_param = np.zeros(R, np.int32)
    rec_q = np.zeros(R, np.float32)
    rec_qbar = np.zeros(R, np.float32)
    rec_start = np.zeros(R, np.int64)
    offsets = np.lib.format.open_memmap(
        path / "offsets.npy", mode="w+", dtype=np.float32,
        shape=(sum(len(c.records) * len(c.vertices) for c in characters), 2),
    )
    chars_meta = []
    li = vi = ri = oi = 0
    for ci, c in enumerate(characters):
        n = c.n_layers
        layer_char[li : li + n] = ci
        layer_start[li : li + n] = vi + c.starts[:-1]
        layer_count[li : li + n] = np.diff(c.starts)
        layer_cls[li : li + n] = [cls_idx[s] for s in c.cls]
        layer_center[li : li + n] = c.centers
        feats[li : li + n] = c.features
        nv = len(c.vertices)
        verts[vi : vi + nv] = c.vertices
        area[vi : vi + nv] = c.area
        for r in c.records:
            rec_char[ri], rec_param[ri], rec_q[ri], rec_qbar[ri] = ci, pidx[r.param], r.q, r.qbar
            rec_start[ri] = oi
            offsets[oi : oi + nv] = r.offsets
            ri += 1
            oi += nv
        chars_meta.append(
            {"name": c.name, "group": c.group, "layer_start": li, "layers": n,
             "vertex_start": vi, "vertices": nv, "augmented": c.augmented,
             "licence": (licences or {}).get(c.name, "unknown"), "layer_names": c.names}
        )
        li += n
        vi += nv
    offsets.flush()
    del offsets
    arrays = dict(
        layer_char=layer_char, layer_start=layer_start, layer_count=layer_count,
        layer_cls=layer_cls, layer_center=layer_center, features=feats, vertices=verts,
        vertex_area=area, rec_char=rec_char, rec_param=rec_param, rec_q=rec_q,
        rec_qbar=rec_qbar, rec_start=rec_start,
    )
    for k, v in arrays.items():
        np.save(path / f"{k}.npy", v)
    manifest = {
        "version": PACK_VERSION, "encoder": encoder, "mesh": mesh, "params": params,
        "classes": list(SUBCLASS_IDS), "feature_dim": int(A), "characters": chars_meta,
    }
    (path / "manifest.json").write_text(json.dumps(manifest, indent=1, ensure_ascii=False) + "\n")


def read_pack(path: Path | str) -> tuple[list[Character], dict]:
    """Characters (records included, offsets memory-mapped) and the manifest of a pack."""
    path = Path(path)
    try:
        manifest = json.loads((path / "manifest.json").read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"{path}: not a Stage 2 pack ({e})") from None
    if manifest.get("version") != PACK_VERSION:
        raise UserError(f"{path}: pack version {manifest.get('version')}, expected {PACK_VERSION}")
    a = {p.stem: np.load(p, mmap_mode="r") for p in path.glob("*.npy")}
    params, classes = manifest["params"], manifest["classes"]
    rec_char = np.asarray(a["rec_char"])
    out = []
    for ci, m in enumerate(manifest["characters"]):
        l0, n, v0, nv = m["layer_start"], m["layers"], m["vertex_start"], m["vertices"]
        counts = np.asarray(a["layer_count"][l0 : l0 + n], np.int64)
        c = Character(
            name=m["name"], group=m["group"],
            vertices=np.asarray(a["vertices"][v0 : v0 + nv]),
            starts=starts(counts),
            cls=[classes[i] for i in a["layer_cls"][l0 : l0 + n]],
            centers=np.asarray(a["layer_center"][l0 : l0 + n]),
            area=np.asarray(a["vertex_area"][v0 : v0 + nv]),
            features=np.asarray(a["features"][l0 : l0 + n], np.float32),
            names=list(m.get("layer_names", [""] * n)),
            augmented=m.get("augmented", ""),
        )
        for ri in np.nonzero(rec_char == ci)[0]:
            s = int(a["rec_start"][ri])
            c.records.append(
                Record(params[int(a["rec_param"][ri])], float(a["rec_q"][ri]),
                       float(a["rec_qbar"][ri]), a["offsets"][s : s + nv])
            )
        out.append(c)
    return out, manifest


def load_packs(paths: list[str]):
    """All characters of the packs (one encoder across them) and their manifests.

    A file that an earlier pack already holds (the same character with the other mesh:
    ``corpus pack --mesh generated``) comes in as a training-only copy, flagged
    ``augmented = "mesh:<mesh>"``: it is trained on, and cross-validation scores each file
    once, on the first pack's meshes, and never trains on a held-out group's copies."""
    chars, manifests, seen = [], [], set()
    for p in paths:
        c, m = read_pack(p)
        chars += [dataclasses.replace(x, augmented=f"mesh:{m['mesh']}")
                  if x.name in seen and not x.augmented else x for x in c]
        seen |= {x.name for x in c if not x.augmented}
        manifests.append(m)
    encs = {m["encoder"] for m in manifests}
    if len(encs) > 1:
        raise UserError(f"--pack: the packs use different appearance encoders ({', '.join(sorted(encs))})")
    return chars, manifests


def rigs_for_characters(paths: list[str], characters: list[Character]) -> dict:
    """{character name: the Rig its records were measured on} for the real characters of
    ``characters`` whose bundle is among ``paths``: the bundle as it is when its vertex
    count is the character's (an artist-mesh pack), else re-meshed as a generated-mesh
    pack re-meshes it (``generated_mesh_rig``); characters matching neither are left out."""
    from bunraku.rig.bundle import load

    by_name = {bundle_name(b): b for b in find_bundles(paths)}
    out = {}
    for c in characters:
        if c.augmented or c.name not in by_name:
            continue
        rig = load(by_name[c.name])
        if int(rig.vertex_starts()[-1]) != len(c.vertices):
            rig = generated_mesh_rig(rig)
        if int(rig.vertex_starts()[-1]) == len(c.vertices):
            out[c.name] = rig
    return out


def characters_from_bundles(paths: list[str], encoder: str) -> tuple[list[Character], dict]:
    """Characters (with records, grouped as packs group them) straight from bundles, for
    scoring without a pack, and {character name: its Rig} (read once, for the pixel
    score)."""
    from bunraku.animate.appearance import FeatureCache, get_encoder
    from bunraku.rig.bundle import load

    cache = FeatureCache(get_encoder(encoder))
    out, rigs = [], {}
    for b in find_bundles(paths):
        rig = load(b)
        c = character_from_rig(rig, bundle_name(b), cache.features([l.texture for l in rig.layers]))
        c.group = bundle_group(b, rig)
        out.append(c)
        rigs[c.name] = rig
    return out, rigs
