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

import time
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy import ndimage

from bunraku.decompose.base import Decomposer
from bunraku.decompose.crop import crop_to_alpha
from bunraku.decompose.fill import fill_hidden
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
#: After the gate, the work is done on the character's alpha box grown by this many
#: pixels (at least the feathering blur's reach), each layer's on its own box: a 2048²
#: illustration's background costs nothing per layer. Outputs are those of the whole
#: canvas, pixel for pixel.
WORK_MARGIN = 8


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
        # The logits' argmax once upsampled to the box, on the character's pixels only.
        (y0, y1), (x0, x1) = _extent(alpha > 0)
        on = alpha[y0:y1, x0:x1] > 0
        labels = np.full((h, w), -1, np.int64)
        labels[y0:y1, x0:x1] = np.where(on, upsampled_argmax(logits[0].numpy(), bs, (y0 - by, y1 - by),
                                                             (x0 - bx, x1 - bx), on), -1)
        return labels

    def _clean(self, labels: np.ndarray) -> np.ndarray:
        char = labels >= 0
        min_px = max(MIN_PX, int(MIN_AREA * char.sum()))
        keep = np.zeros_like(char)
        for c, sl in _class_boxes(labels):
            comp, n = ndimage.label(labels[sl] == c, structure=np.ones((3, 3)))
            sizes = np.bincount(comp.ravel())
            big = np.flatnonzero(sizes >= min_px)
            big = big[big > 0]
            keep[sl] |= np.isin(comp, big)
        if not keep.any():
            return labels
        if not (char & ~keep).any():
            return labels.copy()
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
        boxes = dict(_class_boxes(labels))
        out = labels.copy()
        for left_name in self.labels:
            right_name = mirror_subclass(left_name)
            if not left_name.endswith("_l") or right_name not in idx:
                continue
            li, ri = idx[left_name], idx[right_name]
            if li not in boxes and ri not in boxes:
                continue
            sl = _union_box(boxes.get(li), boxes.get(ri))
            pair = (labels[sl] == li) | (labels[sl] == ri)
            comp, n = ndimage.label(pair, structure=np.ones((3, 3)))
            cx = head if left_name.split("/")[0] in ("hair", "face", "eyes") else body
            out[sl][pair] = np.where(_left_pieces(pair, comp, n, cx, sl[1].start)[pair], li, ri)
        return out

    def _split(self, labels: np.ndarray) -> list[tuple[str, np.ndarray]]:
        char = labels >= 0
        cx = np.nonzero(char)[1].mean()
        min_px = max(MIN_PX, int(SPLIT_AREA * char.sum()))
        parts = []  # (name, mask, sort key)

        def part(name: str, m: np.ndarray, sl: tuple[slice, slice]) -> tuple[str, np.ndarray, tuple]:
            xs = np.nonzero(m)[1]  # the key: the mean column, as np.mean of the whole mask's
            return name, _placed(m, sl, labels.shape), (self.order[name.split(" ")[0]],
                                                        (int(xs.sum()) + len(xs) * sl[1].start) / len(xs))

        for c, sl in _class_boxes(labels):
            sub = self.labels[c]
            mask = labels[sl] == c
            comp, n = ndimage.label(mask, structure=np.ones((3, 3)))
            if sub in SPLIT_BY_SIDE:
                left = _left_pieces(mask, comp, n, cx, sl[1].start)
                right = mask & ~left
                parts += [part(f"{sub} L", left, sl)] if left.any() else []
                parts += [part(f"{sub} R", right, sl)] if right.any() else []
            else:
                parts += [part(sub if k == 0 else f"{sub} #{k + 1}", m, sl)
                          for k, m in enumerate(_components(comp, min_px))]
        parts.sort(key=lambda p: p[2])
        return enclosed_in_front([(name, m) for name, m, _ in parts])

    def decompose(self, image: np.ndarray) -> LayerStack:
        """The stack of ``image``; ``self.timings`` receives seconds per phase (gate,
        segmentation, split: clean, sides, split and order; completion: every layer's
        continuation, fill, feathering and crop)."""
        h, w = image.shape[:2]
        t0 = time.perf_counter()
        g = gate(image)
        if not (g.alpha > 0).any():
            raise UserError("image: no character found (fully transparent or one colour)")
        t1 = time.perf_counter()
        seg = self.segment(g.colour, g.alpha)
        # From here on: the character's alpha box (its origin at even canvas pixels, so
        # that the completion's boxes round as they do on the whole canvas).
        (y0, y1), (x0, x1) = _extent(g.alpha > 0)
        y0, x0 = max(y0 - WORK_MARGIN, 0) & ~1, max(x0 - WORK_MARGIN, 0) & ~1
        y1, x1 = min(y1 + WORK_MARGIN, h), min(x1 + WORK_MARGIN, w)
        t2 = time.perf_counter()
        labels = self._sides(self._clean(seg[y0:y1, x0:x1]))
        parts = self._split(labels)
        t3 = time.perf_counter()
        layers = [l for l in [background_layer(g)] if l is not None]
        alpha, colour = g.alpha[y0:y1, x0:x1], g.colour[y0:y1, x0:x1]
        solid = alpha >= 1.0
        front = np.zeros(labels.shape, bool)
        fronts = []
        for _, m in reversed(parts):
            fronts.append(front.copy())
            front |= m
        fronts.reverse()
        below = np.zeros(labels.shape, bool)
        for (name, visible), in_front in zip(parts, fronts):
            ext = visible.copy()
            if self.complete and in_front.any():
                k = 2 * EXTEND_PX + 1
                ext |= self._continuation(colour, visible, in_front)
                near = _grown(_extent(visible), EXTEND_PX + 1, visible.shape)
                ext[near] |= (cv2.dilate(visible[near].astype(np.uint8), np.ones((k, k), np.uint8)) > 0) & in_front[near]
            ext &= visible | solid
            # the layer's own box, past the feathering blur's reach
            box = _grown(_extent(ext), WORK_MARGIN, ext.shape)
            e, v = ext[box], visible[box]
            a = np.where(v, alpha[box], np.where(e, 1.0, 0.0))
            if self.complete:
                soft = cv2.GaussianBlur(e.astype(np.float64), (0, 0), FEATHER_SIGMA)
                a = np.where(below[box] & e, a * np.minimum(soft, 1.0), a)
            rgb = fill_hidden(colour[box], v, e)
            cropped = crop_to_alpha(rgba_of(rgb, a), x0 + box[1].start, y0 + box[0].start)
            below[box] |= e
            if cropped is None:
                continue
            sub = name.split(" ")[0]
            layers.append(StackLayer(name, sub, *cropped))
        t4 = time.perf_counter()
        self.timings = {"gate": t1 - t0, "segmentation": t2 - t1, "split": t3 - t2, "completion": t4 - t3}
        return LayerStack(w, h, layers, source=self.name, notes=list(g.notes))

    def _continuation(self, colour: np.ndarray, visible: np.ndarray, in_front: np.ndarray) -> np.ndarray:
        """Where a layer continues behind ``in_front``: (H, W) bool, the arrays' pixels
        (their origin at even canvas pixels)."""
        out = np.zeros(visible.shape, bool)
        if self.completion_net is not None and visible.sum() >= completion.MIN_VISIBLE_PX:
            # The network sees its square box only, all zeros off the character: cut
            # that, at an even offset, so that the box rounds the same.
            (y0, y1), (x0, x1) = _extent(visible)
            y0, x0 = y0 & ~1, x0 & ~1  # the box from the visible box alone
            bx, by, bs, _ = completion.crop_box(visible[y0:y1, x0:x1])
            bx, by = bx + x0, by + y0
            h, w = visible.shape
            cut = np.s_[max(by, 0) & ~1:min(by + bs, h), max(bx, 0) & ~1:min(bx + bs, w)]
            out[cut] = completion.predict(self.completion_net, colour[cut], visible[cut], in_front[cut])
            return out
        near = _grown(_extent(visible), 2, visible.shape)
        out[near] = hull_mask(visible[near]) & in_front[near]
        return out


def _bilinear_taps(n_in: int, n_out: int, lo: int, hi: int):
    """Output pixels ``lo``..``hi`` of an ``n_in`` -> ``n_out`` bilinear resize
    (``align_corners=False``): their two input pixels and weights, float32, computed as
    PyTorch's CPU kernel does (fused multiply-adds)."""
    scale = np.float64(np.float32(n_in) / np.float32(n_out))
    src = np.maximum((scale * (np.arange(lo, hi) + 0.5) - 0.5).astype(np.float32), 0)
    i0 = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    lam = np.clip(src - i0.astype(np.float32), 0, 1).astype(np.float32)
    return i0, i0 + (i0 < n_in - 1), (np.float32(1) - lam).astype(np.float32), lam


def _lerp(a: np.ndarray, wa: np.ndarray, b: np.ndarray, wb: np.ndarray) -> np.ndarray:
    """float32 a * wa + b * wb as fma(a, wa, b * wb)."""
    return (a.astype(np.float64) * wa + b * wb).astype(np.float32)


def upsampled_argmax(logits: np.ndarray, size: int, rows: tuple[int, int], cols: tuple[int, int],
                     where: np.ndarray) -> np.ndarray:
    """(rows, cols) int64: the channel argmax of ``logits`` (C, h, w) float32 resized to
    ``size`` x ``size`` as ``F.interpolate(..., mode="bilinear", align_corners=False)``
    would, in the window ``rows`` x ``cols`` ((start, stop) of the resized image), where
    ``where`` (the window's shape) is True (elsewhere: some label). Without the resized
    logits: a pixel whose four input pixels share their argmax has it too (a convex
    combination keeps what is largest at every corner), so only the others, near the
    labels' edges, are interpolated."""
    c, h, w = logits.shape
    r0, r1, h0, h1 = _bilinear_taps(h, size, *rows)
    c0, c1, w0, w1 = _bilinear_taps(w, size, *cols)
    top = logits.argmax(0)
    a, b = top[r0], top[r1]
    out = a[:, c0]
    ys, xs = np.nonzero(where & ((out != a[:, c1]) | (out != b[:, c0]) | (out != b[:, c1])))
    if len(ys):
        y0, y1, x0, x1 = r0[ys], r1[ys], c0[xs], c1[xs]
        wa, wb = w0[xs], w1[xs]
        upper = _lerp(logits[:, y0, x0], wa, logits[:, y0, x1], wb)
        lower = _lerp(logits[:, y1, x0], wa, logits[:, y1, x1], wb)
        out[ys, xs] = _lerp(upper, h0[ys], lower, h1[ys]).argmax(0)
    return out


def _extent(mask: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]]:
    """((y0, y1), (x0, x1)): the rows and columns of ``mask``'s True pixels (not empty)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return (int(rows[0]), int(rows[-1]) + 1), (int(cols[0]), int(cols[-1]) + 1)


def _grown(extent, px: int, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """``extent`` (``_extent``) grown by ``px`` on every side, within ``shape``: slices."""
    (y0, y1), (x0, x1) = extent
    return np.s_[max(y0 - px, 0):min(y1 + px, shape[0]), max(x0 - px, 0):min(x1 + px, shape[1])]


def _class_boxes(labels: np.ndarray) -> list[tuple[int, tuple[slice, slice]]]:
    """(label, the slices of its box) for every label >= 0 of ``labels``, ascending."""
    return [(c, sl) for c, sl in enumerate(ndimage.find_objects(labels + 1)) if sl is not None]


def _union_box(a: tuple[slice, slice] | None, b: tuple[slice, slice] | None) -> tuple[slice, slice]:
    if a is None or b is None:
        return a or b
    return tuple(slice(min(p.start, q.start), max(p.stop, q.stop)) for p, q in zip(a, b))


def _placed(mask: np.ndarray, sl: tuple[slice, slice], shape: tuple[int, int]) -> np.ndarray:
    """``mask`` (the pixels of box ``sl``) on an all-False array of ``shape``."""
    out = np.zeros(shape, bool)
    out[sl] = mask
    return out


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
    boxes = []
    for i, (_, m) in enumerate(parts):
        boxes.append(_grown(_extent(m), 1, m.shape) if m.any() else None)
        if boxes[-1] is not None:
            owner[boxes[-1]][m[boxes[-1]]] = i
    encloser: list[int | None] = []
    for i, (_, m) in enumerate(parts):
        share = np.zeros(len(parts))
        if boxes[i] is not None:
            mb = m[boxes[i]]
            ring = (cv2.dilate(mb.astype(np.uint8), k) > 0) & ~mb
            n = int(ring.sum())
            share = np.bincount(owner[boxes[i]][ring] + 1, minlength=len(parts) + 1)[1:] / max(n, 1)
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


def _left_pieces(mask: np.ndarray, comp: np.ndarray, n: int, cx: float, x0: int = 0) -> np.ndarray:
    """(H, W) bool: the pieces of ``mask`` (``comp``: its ``n`` labelled components) that
    are the character's left, those whose centre lies at or right of column ``cx``
    (the character's left is on the viewer's right); ``x0``: the column of ``mask``'s
    first column in ``cx``'s frame."""
    if n == 0:
        return np.zeros(mask.shape, bool)
    ys, xs = np.nonzero(comp)
    ids = comp[ys, xs]
    # each piece's mean column: exact sums of whole numbers, as ndimage.center_of_mass's
    centres = np.bincount(ids, (xs + x0).astype(np.float64), n + 1)[1:] / np.bincount(ids, None, n + 1)[1:]
    return np.isin(comp, np.flatnonzero(centres >= cx) + 1)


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
