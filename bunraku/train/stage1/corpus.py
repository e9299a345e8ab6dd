"""Training and evaluation data for the learned decomposer, from real rigs.

Every imported Live2D model, posed and rendered, is an illustration whose layers are
known. From a rig at a pose this module makes:

- ``render_pair``: the illustration (RGBA, transparent background) and a per-pixel
  label map of the visible taxonomy subclass (``BACKGROUND`` where no layer is), both
  at the same size. Labels come from a second render of the rig whose textures are
  replaced by one flat palette colour per subclass with binarised alpha (alpha >= 0.5),
  decoded by nearest palette colour; anti-aliased edges between two labels may decode
  to either.
- ``gt_stack``: the ground-truth ordered stack for Live2D-Bench: drawables merged by
  the model's parts (``Layer.part``), one RGBA layer per run of a part's consecutive
  drawables in the pose's draw order (each run rendered alone at the pose), so that
  the stack recomposes the render.

Licences (``docs/corpus.md``): only Live2D original characters may train a
shipped model. Each sample folder's character group (all files of a character on one
side of any split) and licence come from ``bunraku.corpus.characters``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from bunraku.corpus.characters import character_group, licence_category
from bunraku.decompose.crop import crop_to_alpha
from bunraku.decompose.learned.inputs import BACKGROUND, N_LABELS
from bunraku.decompose.stack import LayerStack, StackLayer
from bunraku.rig.model import Rig, prune_masks
from bunraku.rig.taxonomy import SUBCLASS_IDS

# Held out by character group (chosen before any training: a spread of full-body,
# upper-body, male, female and chibi rigs).
HELD_OUT_GROUPS = ("hiyori", "haruto", "koharu", "rice")


def _palette() -> np.ndarray:
    """(N_LABELS, 3) float colours, 85 apart per channel step; background is unused."""
    i = np.arange(N_LABELS)
    return np.stack([i % 4, (i // 4) % 4, i // 16], axis=1).astype(np.float64) * 85.0


PALETTE = _palette()


@dataclasses.dataclass
class CorpusRig:
    name: str  # model file stem
    folder: str  # sample folder
    group: str
    original: bool
    rig: Rig


def import_samples(samples_dir: Path, cache_dir: Path, max_size: int = 512,
                   progress=None) -> list[CorpusRig]:
    """Every ``*.model3.json`` under ``samples_dir``, imported with ``bunraku.corpus``
    (cached as bundles in ``cache_dir``), with its folder's character group and licence
    category (``bunraku.corpus.characters``)."""
    from bunraku.corpus import find_models, load_source
    from bunraku.corpus.convert import to_rig
    from bunraku.rig.bundle import load, save

    out = []
    models = [m for m in find_models(samples_dir) if m.name.endswith(".model3.json")]
    for m in models:
        folder = m.relative_to(samples_dir).parts[0]
        group = character_group(folder)
        original = licence_category(group) == "live2d-original"
        name = m.name[: -len(".model3.json")]
        bundle = cache_dir / f"{folder}__{name}.bunraku"
        if bundle.is_dir():
            rig = load(bundle)
        else:
            rig, _ = to_rig(load_source(m), max_size=max_size)
            save(rig, bundle, overwrite=True)
        out.append(CorpusRig(name, folder, group, original, rig))
        if progress is not None:
            progress(name)
    return out


def random_pose(rig: Rig, rng: np.random.Generator, p_move: float = 0.7) -> dict[str, float]:
    """Each parameter uniform in its range with probability ``p_move``, else default."""
    return {p.id: float(rng.uniform(p.min, p.max)) if rng.random() < p_move else float(p.default)
            for p in rig.parameters}


def label_rig(rig: Rig) -> Rig:
    """``rig`` with every texture a flat palette colour of its subclass, alpha binarised."""
    index = {s: i for i, s in enumerate(SUBCLASS_IDS)}
    layers = []
    for l in rig.layers:
        t = np.zeros_like(l.texture)
        t[..., :3] = PALETTE[index[l.cls]].astype(np.uint8)
        t[..., 3] = np.where(l.texture[..., 3] >= 128, 255, 0)
        layers.append(dataclasses.replace(l, texture=t))
    return dataclasses.replace(rig, layers=layers)


def decode_labels(premultiplied: np.ndarray) -> np.ndarray:
    """A premultiplied label render (H, W, 4) float in [0, 1] -> (H, W) uint8 labels."""
    a = premultiplied[..., 3]
    colour = premultiplied[..., :3] * 255.0 / np.maximum(a, 1e-6)[..., None]
    d = ((colour[..., None, :] - PALETTE[None, None, :BACKGROUND]) ** 2).sum(axis=-1)
    labels = d.argmin(axis=-1).astype(np.uint8)
    labels[a < 0.5] = BACKGROUND
    return labels


class PairRenderer:
    """Renders (illustration, labels) pairs of one rig at many poses."""

    def __init__(self, rig: Rig, size: int):
        from bunraku.render import Renderer

        self.image = Renderer(rig, size)
        self.labels = Renderer(label_rig(rig), size)

    def __call__(self, values: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 4) uint8 straight-alpha image and (H, W) uint8 labels."""
        return self.image.render(values), decode_labels(self.labels.render_premultiplied(values))

    def release(self) -> None:
        self.image.release()
        self.labels.release()


def _subrig(rig: Rig, keep: list[int]) -> Rig:
    """The layers ``keep`` alone, in that order, still clipped by their masks: a mask
    layer outside ``keep`` comes along at opacity 0 (it clips, it does not draw)."""
    ids = {rig.layers[i].id for i in keep}
    clip_only = [j for j, l in enumerate(rig.layers)
                 if l.id not in ids and any(l.id in rig.layers[i].masks for i in keep)]
    # Absolute draw-order tracks refer to the full rig's indices: dropped in a subset
    # rendered alone, whose drawables then draw in the order of ``keep``.
    tracks = [dataclasses.replace(t, draw_order=None) for t in rig.tracks if t.layer in ids]
    tracks += [dataclasses.replace(t, draw_order=None, opacity=None) for t in rig.tracks
               if t.layer in {rig.layers[j].id for j in clip_only}
               and (t.offsets.any() or t.opacity is None)]
    layers = [rig.layers[i] for i in keep] + [dataclasses.replace(rig.layers[j], opacity=0.0) for j in clip_only]
    return dataclasses.replace(rig, layers=prune_masks(layers), tracks=tracks)


def gt_stack(rig: Rig, values: dict[str, float], size: int) -> LayerStack:
    """Ground-truth stack at a pose: one layer per run of consecutive drawables of one part
    (``Layer.part``) in the pose's draw order, merged, back to front. A part whose
    drawables interleave with another's (an iris drawn between two face drawables) gives
    one layer per run, named ``part#k``: merging it whole would reorder drawables and the
    stack would no longer recompose the render. ``cls``: the most common subclass of the
    run's drawables (by texture area). Canvas: the render size (longest side ``size``)."""
    from bunraku.render import Renderer
    from bunraku.render.gl import output_size
    from bunraku.rig.pose import pose

    w, h = output_size(rig, size)
    p = pose(rig, values)
    runs: list[tuple[str, list[int]]] = []
    for i in p.order:
        if p.opacity[i] <= 0:
            continue
        part = rig.layers[i].part or rig.layers[i].id
        if runs and runs[-1][0] == part:
            runs[-1][1].append(int(i))
        else:
            runs.append((part, [int(i)]))
    count: dict[str, int] = {}
    for part, _ in runs:
        count[part] = count.get(part, 0) + 1
    seen: dict[str, int] = {}
    layers = []
    for part, idx in runs:
        seen[part] = seen.get(part, 0) + 1
        name = part if count[part] == 1 else f"{part}#{seen[part]}"
        # In pose order, without draw-order tracks: the run draws as it does in the rig.
        r = Renderer(_subrig(rig, idx), size)
        try:
            img = r.render(values)
        finally:
            r.release()
        cropped = crop_to_alpha(img)
        if cropped is None:
            continue
        area: dict[str, float] = {}
        for i in idx:
            area[rig.layers[i].cls] = area.get(rig.layers[i].cls, 0.0) + float(
                (rig.layers[i].texture[..., 3] > 0).sum())
        cls = max(sorted(area), key=area.get)
        layers.append(StackLayer(name, cls, *cropped))
    return LayerStack(w, h, layers, source="ground truth")
