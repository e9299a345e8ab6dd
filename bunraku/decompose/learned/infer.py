"""The learned CPU decomposer: segmentation network -> ordered, completed RGBA layers.

1. Gate (``gate``): the character's alpha and colour; a uniform background becomes a
   static layer.
2. Segment: the character's square alpha box at the network's input size; logits
   upsampled (bilinear) back to canvas pixels; argmax over the 32 subclasses.
3. Clean, sides and split: connected components of each subclass smaller than
   ``MIN_AREA`` of the character (or ``MIN_PX``) take the label of the nearest kept
   pixel; every component of at least ``SPLIT_AREA`` of the character is a layer of its
   own (the smaller ones join the nearest of them), except for unpaired detachable parts
   (``SPLIT_BY_SIDE``: tails, ornaments, accessories), whose components, however small,
   split into a left and a right layer about the character's centre. Before the
   split, paired subclasses (eyes, brows, ears, side hair, arms, hands, legs) get their
   side from their position (``_sides``), not from the network.
4. Order: by the subclass's mean draw position in the training rigs (``meta
   ["draw_order"]``), ties by x; then a part mostly enclosed by another is moved in
   front of it (``enclosed_in_front``).
5. Completion (``complete=True``): each layer continues behind the layers in front of
   it where the completion network (``completion``) predicts it does; without that
   network (the classical floor), within its convex hull (per component). Either way
   also ``EXTEND_PX`` around its edge, and the hidden pixels are filled by
   ``fill.pull_push`` from its visible ones. Without completion the layers are the
   visible cut (the "segmentation without inpainting" baseline).
6. Soft edges: the gate's soft silhouette alpha; internal edges feathered by a Gaussian
   (``FEATHER_SIGMA``) where a layer behind continues under them. No layer continues
   under the soft silhouette rim (where the gate's alpha is below 1): anything there
   would show through the rim and change the illustration before anything moves.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

from bunraku.decompose.base import Decomposer
from bunraku.decompose.crop import crop_to_alpha
from bunraku.decompose.fill import pull_push
from bunraku.decompose.gate import gate
from bunraku.decompose.learned import completion
from bunraku.decompose.learned.completion import CompletionNet
from bunraku.decompose.learned.inputs import fit_box, to_input
from bunraku.decompose.learned.net import make_input
from bunraku.decompose.learned.weights import WEIGHTS_NAME, load_weights
from bunraku.decompose.single import background_layer, rgba_of
from bunraku.decompose.stack import LayerStack, StackLayer
from bunraku.errors import UserError
from bunraku.rig.taxonomy import mirror_subclass

MIN_AREA = 0.002
MIN_PX = 24
# Chosen on the held-out benchmark (``bench_stage1.py``) among 0.5, 1, 2 and 4 %
# (docs/history/stage1-log.md).
SPLIT_AREA = 0.01
EXTEND_PX = 2
FEATHER_SIGMA = 0.7
SPLIT_BY_SIDE = ("hair/tail", "head_accessory/ornament", "torso/accessory")
ENCLOSED = 0.6
COMPLETION_NAME = "completion.safetensors"


def shipped_weights(name: str = WEIGHTS_NAME) -> Path | None:
    p = Path(__file__).with_name("weights") / name
    return p if p.is_file() else None


class LearnedDecomposer(Decomposer):
    name = "learned-segnet"

    def __init__(self, net, meta: dict, complete: bool = True, completion_net: CompletionNet | None = None):
        """``completion_net``: the learned shape completion; None with ``complete`` =
        the classical floor (convex hull)."""
        self.net, self.meta, self.complete = net, meta, complete
        self.completion_net = completion_net if complete else None
        self.labels: list[str] = meta["labels"]
        self.order = meta["draw_order"]
        if not complete:
            self.name = "learned-segnet-nocompletion"
        elif completion_net is None:
            self.name = "learned-segnet-classical-completion"

    @classmethod
    def load(cls, path: Path | None = None, complete: bool = True,
             completion_path: Path | None | bool = None) -> LearnedDecomposer:
        """``completion_path``: completion weights (None: the shipped ones if any;
        False: the classical completion)."""
        path = path or shipped_weights()
        if path is None:
            raise UserError("learned decomposer: no weights file shipped or given")
        net, meta = load_weights(path)
        comp = None
        if complete and completion_path is not False:
            cpath = completion_path or shipped_weights(COMPLETION_NAME)
            if cpath is not None:
                comp, _ = load_weights(cpath, CompletionNet)
        return cls(net, meta, complete, comp)

    def segment(self, colour: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """(H, W) int label indices into ``self.labels`` (-1 off the character)."""
        h, w = alpha.shape
        box = fit_box(alpha)
        rgba = rgba_of(colour, alpha)
        x = torch.from_numpy(to_input(rgba, box, self.meta["input"])[None])
        with torch.inference_mode():
            logits = self.net(make_input(x))
        bx, by, bs, _ = box
        # Upsample only the part of the box inside the canvas.
        x0, y0, x1, y1 = max(bx, 0), max(by, 0), min(bx + bs, w), min(by + bs, h)
        up = F.interpolate(logits, size=(bs, bs), mode="bilinear", align_corners=False)[0]
        labels = np.full((h, w), -1, np.int64)
        labels[y0:y1, x0:x1] = up[:, y0 - by:y1 - by, x0 - bx:x1 - bx].argmax(0).numpy()
        labels[alpha <= 0] = -1
        return labels

    def _clean(self, labels: np.ndarray) -> np.ndarray:
        char = labels >= 0
        min_px = max(MIN_PX, int(MIN_AREA * char.sum()))
        keep = np.zeros_like(char)
        for c in np.unique(labels[char]):
            comp, n = ndimage.label(labels == c, structure=np.ones((3, 3)))
            sizes = np.bincount(comp.ravel())
            big = np.flatnonzero(sizes >= min_px)
            big = big[big > 0]
            keep |= np.isin(comp, big)
        if not keep.any():
            return labels
        _, (iy, ix) = ndimage.distance_transform_edt(~keep, return_indices=True)
        out = labels[iy, ix]
        out[~char] = -1
        return out

    def _sides(self, labels: np.ndarray) -> np.ndarray:
        """``labels`` with every paired subclass's side (``_l`` / ``_r``) set by position:
        each connected piece of the pair is the character's left if its centre lies right
        of the face's centre (head parts) or the torso's (arms, legs), as seen. The
        network often gives both eyes one side; Stage 2 then blinks both with one
        parameter and neither with the other."""
        char = labels >= 0
        idx = {n: i for i, n in enumerate(self.labels)}

        def centre_x(names: tuple[str, ...]) -> float:
            m = np.isin(labels, [idx[n] for n in names if n in idx])
            return float(np.nonzero(m if m.sum() >= MIN_PX else char)[1].mean())

        head = centre_x(("face/skin",))
        body = centre_x(("torso/body", "torso/garment", "torso/neck", "lower_body/skirt"))
        out = labels.copy()
        for left_name in self.labels:
            right_name = mirror_subclass(left_name)
            if not left_name.endswith("_l") or right_name not in idx:
                continue
            li, ri = idx[left_name], idx[right_name]
            pair = (labels == li) | (labels == ri)
            comp, n = ndimage.label(pair, structure=np.ones((3, 3)))
            cx = head if left_name.split("/")[0] in ("hair", "face", "eyes") else body
            out[pair] = np.where(_left_pieces(pair, comp, n, cx)[pair], li, ri)
        return out

    def _split(self, labels: np.ndarray) -> list[tuple[str, np.ndarray]]:
        char = labels >= 0
        cx = np.nonzero(char)[1].mean()
        min_px = max(MIN_PX, int(SPLIT_AREA * char.sum()))
        parts = []
        for c in np.unique(labels[char]):
            sub = self.labels[c]
            mask = labels == c
            comp, n = ndimage.label(mask, structure=np.ones((3, 3)))
            if sub in SPLIT_BY_SIDE:
                left = _left_pieces(mask, comp, n, cx)
                right = mask & ~left
                parts += [(f"{sub} L", left)] if left.any() else []
                parts += [(f"{sub} R", right)] if right.any() else []
            else:
                parts += [(sub if k == 0 else f"{sub} #{k + 1}", m)
                          for k, m in enumerate(_components(comp, min_px))]
        parts.sort(key=lambda p: (self.order[p[0].split(" ")[0]], np.nonzero(p[1])[1].mean()))
        return enclosed_in_front(parts)

    def decompose(self, image: np.ndarray) -> LayerStack:
        h, w = image.shape[:2]
        g = gate(image)
        if not (g.alpha > 0).any():
            raise UserError("image: no character found (fully transparent or one colour)")
        labels = self._sides(self._clean(self.segment(g.colour, g.alpha)))
        parts = self._split(labels)
        layers = [l for l in [background_layer(g)] if l is not None]
        masks = [m for _, m in parts]
        front = np.zeros((h, w), bool)
        fronts = []
        for m in reversed(masks):
            fronts.append(front.copy())
            front |= m
        fronts.reverse()
        below = np.zeros((h, w), bool)
        colour = g.colour.astype(np.float64)
        for (name, visible), in_front in zip(parts, fronts):
            ext = visible.copy()
            if self.complete and in_front.any():
                k = 2 * EXTEND_PX + 1
                ext |= self._continuation(g.colour, visible, in_front)
                ext |= (cv2.dilate(visible.astype(np.uint8), np.ones((k, k), np.uint8)) > 0) & in_front
            ext &= visible | (g.alpha >= 1.0)
            alpha = np.where(visible, g.alpha, np.where(ext, 1.0, 0.0))
            if self.complete:
                soft = cv2.GaussianBlur(ext.astype(np.float64), (0, 0), FEATHER_SIGMA)
                alpha = np.where(below & ext, alpha * np.minimum(soft, 1.0), alpha)
            rgb = _fill(colour, visible, ext)
            cropped = crop_to_alpha(rgba_of(rgb, alpha))
            below |= ext
            if cropped is None:
                continue
            sub = name.split(" ")[0]
            layers.append(StackLayer(name, sub, *cropped))
        return LayerStack(w, h, layers, source=self.name, notes=list(g.notes))

    def _continuation(self, colour: np.ndarray, visible: np.ndarray, in_front: np.ndarray) -> np.ndarray:
        """Where a layer continues behind ``in_front``: (H, W) bool."""
        if self.completion_net is not None and visible.sum() >= completion.MIN_VISIBLE_PX:
            return completion.predict(self.completion_net, colour, visible, in_front)
        return hull_mask(visible) & in_front


def enclosed_in_front(parts: list[tuple[str, np.ndarray]]) -> list[tuple[str, np.ndarray]]:
    """``parts`` (back to front) reordered so that a part mostly enclosed by another
    (``ENCLOSED`` of the pixels just outside it belong to that one: an eye in the face, a
    mouth in the face, a ribbon in the hair) is drawn in front of it. A region surrounded
    by another is far more often a part lying on it than a hole in it showing what is
    behind, and the subclass table cannot tell two close positions apart (it puts
    mouth/lips just behind face/skin)."""
    if not parts:
        return parts
    k = np.ones((3, 3), np.uint8)
    owner = np.full(parts[0][1].shape, -1, np.int64)  # the part index of every pixel
    for i, (_, m) in enumerate(parts):
        owner[m] = i
    encloser: list[int | None] = []
    for i, (_, m) in enumerate(parts):
        ring = (cv2.dilate(m.astype(np.uint8), k) > 0) & ~m
        n = int(ring.sum())
        share = np.bincount(owner[ring] + 1, minlength=len(parts) + 1)[1:] / max(n, 1)
        share[i] = 0.0
        best = int(np.argmax(share))
        encloser.append(best if share[best] >= ENCLOSED else None)
    order = list(range(len(parts)))
    for _ in range(len(parts)):  # enough passes for any chain of enclosures
        moved = False
        for a, b in enumerate(encloser):
            if b is not None and order.index(a) < order.index(b) and encloser[b] != a:
                order.remove(a)
                order.insert(order.index(b) + 1, a)
                moved = True
        if not moved:
            break
    return [parts[i] for i in order]


def _left_pieces(mask: np.ndarray, comp: np.ndarray, n: int, cx: float) -> np.ndarray:
    """(H, W) bool: the pieces of ``mask`` (``comp``: its ``n`` labelled components) that
    are the character's left, those whose centre lies at or right of canvas column ``cx``
    (the character's left is on the viewer's right)."""
    if n == 0:
        return np.zeros(mask.shape, bool)
    centres = ndimage.center_of_mass(mask, comp, range(1, n + 1))
    return np.isin(comp, [i + 1 for i, (_, x) in enumerate(centres) if x >= cx])


def _components(comp: np.ndarray, min_px: int) -> list[np.ndarray]:
    """The components of the labelling ``comp`` (0 = outside) of at least ``min_px``
    pixels, largest first, each with the smaller components nearest to it; all of them
    as one mask when fewer than two are that large."""
    sizes = np.bincount(comp.ravel())[1:]
    big = [i + 1 for i in np.argsort(-sizes, kind="stable") if sizes[i] >= min_px]
    if len(big) < 2:
        return [comp > 0]
    seeds = np.where(np.isin(comp, big), comp, 0)
    _, (iy, ix) = ndimage.distance_transform_edt(seeds == 0, return_indices=True)
    owner = np.where(comp > 0, seeds[iy, ix], 0)
    return [owner == i for i in big]


def hull_mask(mask: np.ndarray) -> np.ndarray:
    """The union of the convex hulls of ``mask``'s connected components."""
    out = np.zeros(mask.shape, np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    for c in contours:
        cv2.fillConvexPoly(out, cv2.convexHull(c), 1)
    return out > 0


def _fill(colour: np.ndarray, visible: np.ndarray, ext: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: ``colour`` on ``visible``, pull-push filled on ``ext`` only."""
    out = np.zeros(colour.shape, np.uint8)
    hidden = ext & ~visible
    out[visible] = colour[visible].astype(np.uint8)
    if hidden.any():
        ys, xs = np.nonzero(ext)
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        region = pull_push(colour[y0:y1, x0:x1], visible[y0:y1, x0:x1])
        hid = hidden[y0:y1, x0:x1]
        out[y0:y1, x0:x1][hid] = np.round(region[hid]).clip(0, 255).astype(np.uint8)
    return out
