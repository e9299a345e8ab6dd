"""Stage 2 training and evaluation data: characters, their (parameter, keypose) records,
and the packed on-disk form.

A *character* is the rest state of a rig (layer meshes in the shared frame, classes,
appearance features); a *record* is one (parameter, keypose) of it with the artist's
displacement of every vertex of every layer (frame units, zero on layers the parameter
does not move). Records come from posing the rig, so tracks with any key layout are read
the same way the runtime reads them (``bunraku.rig.pose``).

The rest state of a rig with records is its *neutral* pose (``neutral_values``: every
standard parameter at its standard default, the face and body turned to the viewer),
not the rig's own defaults: a few rigs are drawn posed (izumi's default is
``ParamAngleX`` = -30 and ``ParamBodyAngleX`` = -10, hibiki's ``ParamBodyAngleX`` = 10),
and measured from there their head turn moves one way at every key.

Pack layout (a directory; every array ``.npy``, memory-mapped on load):
``manifest.json`` (version, encoder, mesh kind, parameter names, characters with their
group and counts), ``layer_*`` per layer, ``vertices`` / ``vertex_area`` per vertex,
``features`` (float16) per layer, ``rec_*`` per record, ``offsets`` (float32) with each
record holding its character's whole vertex set.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bunraku.animate.prior import PRIOR_SCALE
from bunraku.errors import UserError
from bunraku.rig.model import Rig
from bunraku.rig.parameters import STANDARD, canonical_id
from bunraku.rig.pose import Poser
from bunraku.rig.taxonomy import SUBCLASS_IDS

PACK_VERSION = 1


@dataclass
class Record:
    param: str  # canonical parameter id
    q: float  # keypose value in the rig's own units
    qbar: float  # 2(q - min)/(max - min) - 1
    offsets: np.ndarray  # (V, 2) float32 frame units, all layers concatenated


@dataclass
class Character:
    """Rest geometry of one character. ``vertices`` (V, 2) frame units, all layers back
    to front concatenated; ``starts`` (L+1,) layer boundaries into it; ``cls`` (L,)
    subclass ids; ``centers`` (L, 2) layer box centres, frame units; ``area`` (V,)
    per-vertex area weight (a third of every incident triangle's area, frame units²);
    ``features`` (L, A) appearance φ; ``names`` layer names."""

    name: str
    group: str
    vertices: np.ndarray
    starts: np.ndarray
    cls: list[str]
    centers: np.ndarray
    area: np.ndarray
    features: np.ndarray
    names: list[str]
    records: list[Record] = field(default_factory=list)
    augmented: str = ""  # "" for real data, else the augmentation that made it

    @property
    def n_layers(self) -> int:
        return len(self.cls)

    def layer_of_vertex(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_layers), np.diff(self.starts))


# Characters that share art across files (shared/data/README.md "Same character, several
# files"): a name matching the pattern belongs to the group.
_GROUPS: list[tuple[str, str]] = [
    (r"^haru(\d+|2)?$", "haru"),
    (r"^mao(_sdk\d+|_pro.*)?$", "mao"),
    (r"^wanko(_touch)?$", "wanko"),
    (r"^(hijiki|tororo)$", "hijiki"),
    (r"^(ni-j|nico|nietzsche|nipsilon|nito)$", "nito"),
    (r"^(kei|mrzane)", "kei"),
    (r"^epsilon", "epsilon"),
    (r"^hiyori", "hiyori"),
    (r"^natori", "natori"),
]


def character_group(name: str) -> str:
    """The same-character group of a model name (``haru02`` -> ``haru``); names in no
    listed family are their own group (lower-cased, version suffixes dropped)."""
    n = name.strip().lower()
    n = re.sub(r"\.(model3?|moc3?)(\.json)?$", "", n)
    for pat, group in _GROUPS:
        if re.search(pat, n):
            return group
    return re.sub(r"(_illust|_t\d+|_v\d+|\d+_\d+)$", "", n)


def vertex_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N,) a third of the summed area of each vertex's incident triangles (units²)."""
    out = np.zeros(len(vertices), np.float64)
    if len(triangles):
        p = vertices[triangles].astype(np.float64)
        a = 0.5 * np.abs(
            (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
            - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1])
        )
        np.add.at(out, triangles.reshape(-1), np.repeat(a / 3.0, 3))
    return out.astype(np.float32)


def neutral_values(rig: Rig) -> dict[str, float]:
    """{parameter id: its neutral value in the rig's units}: the standard default
    (``STANDARD``, by canonical id) where the rig's range holds it, else the rig's own
    default (non-standard parameters, and standard ones with an unusual range)."""
    out = {}
    for p in rig.parameters:
        std = STANDARD.get(canonical_id(p.id))
        out[p.id] = float(std.default) if std is not None and p.min <= std.default <= p.max else float(p.default)
    return out


def neutral_vertices(rig: Rig) -> list[np.ndarray]:
    """Per layer, its (V, 2) vertices (shared frame) in the neutral pose."""
    return Poser(rig)(neutral_values(rig)).vertices


def rig_records(rig: Rig, params: list[str] | None = None) -> list[Record]:
    """Every keypose of every parameter (canonical id; only ``params`` if given) but the
    neutral one, with its displacement field from the neutral pose, skipping keyposes
    that move nothing."""
    poser = Poser(rig)
    neutral = neutral_values(rig)
    rest = poser(neutral)
    rest_v = np.concatenate(rest.vertices) if rest.vertices else np.zeros((0, 2))
    keys: dict[str, set[float]] = {}
    for t in rig.tracks:
        keys.setdefault(t.parameter, set()).update(float(k) for k in t.keys)
    out = []
    for p in rig.parameters:
        cid = canonical_id(p.id)
        if p.id not in keys or (params is not None and cid not in params) or p.max <= p.min:
            continue
        for q in sorted(keys[p.id]):
            if abs(q - neutral[p.id]) < 1e-6 or q < p.min - 1e-6 or q > p.max + 1e-6:
                continue
            off = np.concatenate(poser({**neutral, p.id: q}).vertices) - rest_v
            if not np.any(np.abs(off) > 0):
                continue
            qbar = 2.0 * (q - p.min) / (p.max - p.min) - 1.0
            out.append(Record(cid, float(q), float(qbar), off.astype(np.float32)))
    return out


def character_from_rig(rig: Rig, name: str, features: np.ndarray, with_records: bool = True) -> Character:
    """A Character (rest geometry, features (L, A) in layer order) from a rig. With
    records, the rest geometry is the neutral pose the records are measured from;
    without (inference), the rig's meshes as they are."""
    counts = [l.mesh.vertex_count for l in rig.layers]
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    rest = neutral_vertices(rig) if with_records else [l.mesh.vertices for l in rig.layers]
    verts = np.concatenate(rest).astype(np.float32) if rig.layers else np.zeros((0, 2), np.float32)
    area = (
        np.concatenate([vertex_areas(v, l.mesh.triangles) for v, l in zip(rest, rig.layers)])
        if rig.layers
        else np.zeros(0, np.float32)
    )
    centers = np.array(
        [rig.canvas.to_frame([l.box[0] + l.box[2] / 2.0, l.box[1] + l.box[3] / 2.0]) for l in rig.layers],
        np.float32,
    ).reshape(-1, 2)
    return Character(
        name=name,
        group=character_group(name),
        vertices=verts,
        starts=starts,
        cls=[l.cls for l in rig.layers],
        centers=centers,
        area=area,
        features=np.asarray(features, np.float32),
        names=[l.name for l in rig.layers],
        records=rig_records(rig) if with_records else [],
    )


# ----------------------------------------------------------------------------- packs


def write_pack(path: Path, characters: list[Character], encoder: str, mesh: str,
               licences: dict[str, str] | None = None) -> None:
    """Write ``characters`` as a pack directory at ``path`` (which must not exist; the
    caller renames a temp directory into place). ``licences``: {character name:
    licence category}, recorded per character."""
    path.mkdir(parents=True)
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
            starts=np.concatenate([[0], np.cumsum(counts)]),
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


# --------------------------------------------------------------------- model batches


@dataclass
class Sample:
    """One model input: a (possibly subsampled) character at one record. Token arrays
    are (T, ...); ``layer_pos`` maps each token to its layer's position in the sample's
    layer list; ``layers`` the original layer indices kept; ``vidx`` the original vertex
    indices kept; ``amplitude`` the peak |Δv|_∞ of the token's layer over all its
    vertices; ``target`` (T, 2) artist Δv (zeros at inference)."""

    vertices: np.ndarray
    layer_pos: np.ndarray
    layers: np.ndarray
    vidx: np.ndarray
    features: np.ndarray
    param: int
    qbar: float
    target: np.ndarray
    amplitude: np.ndarray
    classes: np.ndarray  # (len(layers),) index into SUBCLASS_IDS
    prior: np.ndarray  # (len(layers), 2) prior displacement / PRIOR_SCALE (zeros without one)


def layer_amplitudes(c: Character, offsets: np.ndarray) -> np.ndarray:
    """(L,) the peak |Δv|_∞ of each layer (a_i of Eq. 12), frame units."""
    peak = np.abs(np.asarray(offsets, np.float32)).max(axis=1)
    out = np.zeros(c.n_layers, np.float32)
    nz = np.diff(c.starts) > 0
    out[nz] = np.maximum.reduceat(peak, c.starts[:-1][nz]) if peak.size else 0.0
    return out


def make_sample(
    c: Character,
    param: int,
    qbar: float,
    offsets: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    max_vertices: int | None = None,
    max_layers: int | None = None,
    max_tokens: int | None = None,
    prior: np.ndarray | None = None,
) -> Sample:
    """Build a model input. With ``rng`` and caps (training), keep at most ``max_layers``
    random layers (in stack order) and at most ``max_vertices`` random vertices of each,
    lowering the per-layer cap until the total is within ``max_tokens``. Without them
    (inference, evaluation) every vertex of every layer is a token. ``prior`` (L, 2):
    each layer's motion-prior displacement (frame units) for a model that takes one."""
    L = c.n_layers
    counts = np.diff(c.starts)
    layers = np.arange(L)
    if rng is not None and max_layers is not None and L > max_layers:
        layers = np.sort(rng.choice(L, max_layers, replace=False))
    cap = max_vertices
    if rng is not None and max_tokens is not None:
        cap = cap or int(counts.max(initial=1))
        while cap > 1 and np.minimum(counts[layers], cap).sum() > max_tokens:
            cap -= 1
    vidx, pos = [], []
    for j, li in enumerate(layers):
        idx = np.arange(c.starts[li], c.starts[li + 1])
        if rng is not None and cap is not None and len(idx) > cap:
            idx = np.sort(rng.choice(idx, cap, replace=False))
        vidx.append(idx)
        pos.append(np.full(len(idx), j, np.int64))
    vidx_a = np.concatenate(vidx) if vidx else np.zeros(0, np.int64)
    pos_a = np.concatenate(pos) if pos else np.zeros(0, np.int64)
    if offsets is None:
        target = np.zeros((len(vidx_a), 2), np.float32)
        amp = np.zeros(len(vidx_a), np.float32)
    else:
        off = np.asarray(offsets, np.float32)
        target = off[vidx_a]
        amp = layer_amplitudes(c, off)[layers][pos_a]
    return Sample(
        vertices=np.asarray(c.vertices[vidx_a], np.float32),
        layer_pos=pos_a, layers=layers, vidx=vidx_a,
        features=np.asarray(c.features[layers], np.float32),
        param=int(param), qbar=float(qbar), target=target, amplitude=amp,
        classes=np.array([_CLASS_INDEX[c.cls[li]] for li in layers], np.int64),
        prior=(np.zeros((len(layers), 2), np.float32) if prior is None
               else (np.asarray(prior, np.float32)[layers] / PRIOR_SCALE)),
    )


def collate(samples: list[Sample], device="cpu") -> dict:
    """Pad a list of samples into model tensors (see ``KeyposeTransformer.forward``)."""
    import torch

    B = len(samples)
    T = max(1, max(len(s.vertices) for s in samples))
    Lm = max(1, max(len(s.layers) for s in samples))
    A = samples[0].features.shape[1]
    v = np.zeros((B, T, 2), np.float32)
    tl = np.full((B, T), -1, np.int64)
    valid = np.zeros((B, T), bool)
    feats = np.zeros((B, Lm, A), np.float32)
    lcls = np.zeros((B, Lm), np.int64)
    lpri = np.zeros((B, Lm, 2), np.float32)
    tgt = np.zeros((B, T, 2), np.float32)
    amp = np.zeros((B, T), np.float32)
    for i, s in enumerate(samples):
        n = len(s.vertices)
        v[i, :n], tl[i, :n], valid[i, :n] = s.vertices, s.layer_pos, True
        feats[i, : len(s.layers)] = s.features
        lcls[i, : len(s.layers)] = s.classes
        lpri[i, : len(s.layers)] = s.prior
        tgt[i, :n], amp[i, :n] = s.target, s.amplitude
    t = lambda x: torch.from_numpy(x).to(device)  # noqa: E731
    return {
        "vertices": t(v), "token_layer": t(tl), "valid": t(valid),
        "n_layers": torch.tensor([len(s.layers) for s in samples], device=device),
        "layer_features": t(feats), "layer_class": t(lcls), "layer_prior": t(lpri),
        "param": torch.tensor([s.param for s in samples], device=device),
        "qbar": torch.tensor([s.qbar for s in samples], dtype=torch.float32, device=device),
        "target": t(tgt), "amplitude": t(amp),
    }


MODEL_INPUTS = ("vertices", "token_layer", "valid", "n_layers", "layer_features", "param", "qbar",
                "layer_class", "layer_prior")
_CLASS_INDEX = {c: i for i, c in enumerate(SUBCLASS_IDS)}
