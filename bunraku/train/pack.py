"""``bunraku corpus pack``: imported bundles -> a Stage 2 training pack.

A pack (layout in ``bunraku.train.dataset``) holds every character's rest meshes,
appearance features (computed once here, with the named encoder), and every
(parameter, keypose) record with the artist's displacement of every vertex. Each
character carries its same-character group, so splits keep all files of a character on
one side, and its licence category (``live2d-original`` or ``third-party``, after
``shared/data/README.md``), so a shipped model can be trained on originals only.

``--mesh generated`` replaces each layer's artist mesh by the mesh generated from alpha
(what inference sees) with the ground truth transferred onto it
(``generated_mesh_rig``). ``--augment mirror`` adds each character's
left-right mirror (``bunraku.corpus.augment``) as an extra, flagged character of the
same group.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bunraku.errors import UserError
from bunraku.train.dataset import character_from_rig, character_group, write_pack

#: Groups of the characters Live2D lists as its own originals (shared/data/README.md).
LIVE2D_ORIGINAL = frozenset({
    "haru", "hiyori", "mao", "mark", "rice", "wanko", "epsilon", "gantzert_felixander",
    "kei", "chitose", "haruto", "koharu", "hibiki", "hijiki", "izumi", "nito", "shizuku",
    "simple", "tsumiki",
})


def licence_category(group: str) -> str:
    return "live2d-original" if group in LIVE2D_ORIGINAL else "third-party"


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
    from bunraku.rig.model import Layer, Track

    layers, new_mesh = [], {}
    for i, l in enumerate(rig.layers):
        m = layer_mesh(l.texture, l.box, rig.canvas, budget=budget, seed=seed + i)
        if m.vertex_count:
            layers.append(Layer(l.id, l.name, l.cls, l.texture, l.box, m, l.opacity, l.part))
            new_mesh[l.id] = (l.mesh, m)
    tracks = []
    for t in rig.tracks:
        if t.layer not in new_mesh:
            continue
        src, dst = new_mesh[t.layer]
        off = transfer_displacements(src.vertices, src.triangles, t.offsets, dst.vertices)
        tracks.append(Track(t.layer, t.parameter, t.keys, off.astype(np.float32), t.opacity, t.draw_order))
    return dataclasses.replace(rig, layers=layers, tracks=tracks)


def mirrored(rig):
    from bunraku.corpus.augment import mirror

    return mirror(rig)


def pack_bundles(bundles: list[Path], out: Path, mesh: str = "artist", augment: list[str] | None = None,
                 only_original: bool = False, encoder: str | None = None, force: bool = False,
                 progress: bool = True, feature_cache: str | None = None) -> dict:
    """Write a pack at ``out`` from ``bundles``; returns its summary."""
    from bunraku.animate.appearance import DEFAULT_ENCODER, FeatureCache, get_encoder
    from bunraku.rig.bundle import load

    if out.exists() and not force:
        raise UserError(f"{out}: already exists (pass --force to replace it)")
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
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    shutil.rmtree(tmp)
    try:
        write_pack(tmp, chars, enc.spec, mesh, {c.name: licence_category(c.group) for c in chars})
        if out.exists():
            shutil.rmtree(out)
        tmp.replace(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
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


def _pack(args) -> int:
    s = pack_bundles(find_bundles(args.bundles), Path(args.output), args.mesh, args.augment,
                     args.only_original, args.encoder, args.force, feature_cache=args.feature_cache)
    print(f"wrote {args.output}: {s['characters']} characters (+{s['augmented']} augmented) in "
          f"{s['groups']} groups, {s['records']} records, {s['layers']} layers, "
          f"{s['mean_vertices_per_layer']:.1f} vertices a layer"
          + (f"; left out (not Live2D originals): {', '.join(s['skipped'])}" if s["skipped"] else ""))
    return 0


def register(subparsers) -> None:
    from bunraku.corpus.commands import add_corpus_subcommand

    p = add_corpus_subcommand("pack", "write Stage 2 training records from imported bundles", subparsers)
    p.add_argument("bundles", nargs="+", metavar="BUNDLE_OR_DIR", help="bundles, or folders of bundles")
    p.add_argument("-o", "--output", required=True, metavar="PACK", help="output pack directory")
    p.add_argument("--mesh", choices=("artist", "generated"), default="artist",
                   help="artist meshes (default) or generated meshes with transferred ground truth")
    p.add_argument("--augment", action="append", choices=("mirror",), default=[],
                   help="add augmented copies of every character (repeatable)")
    p.add_argument("--only-original", action="store_true",
                   help="keep only Live2D original characters (what a shipped model may train on)")
    p.add_argument("--encoder", default=None, help="appearance encoder spec (default efficientnet-lite0)")
    p.add_argument("--feature-cache", default=None, metavar="DIR",
                   help="keep appearance features here between runs (one .npy per layer texture)")
    p.add_argument("--force", action="store_true", help="replace an existing pack")
    p.set_defaults(func=_pack)
