"""Eyes rebuilt from their pixels, so that a decomposed illustration can blink.

A segmenter's eye layers are a few percent of a full-body image and come out mixed: an
"iris" holding the whole eye, a "white" holding skin, one lash layer with both lids, an
eye white's rim given to the face or the blush. What a blink and a glance need is the
layering an artist draws: the white, completed under the iris; the iris (pupil and
highlights included) on it, clipped to it by the rig (``bunraku.animate.clipping``);
the lower and the upper lash on top; and the face skin completed under all of it, so
that a shut eye shows skin.

Per side, the *eye region* is what the stack's eye layers of that side show where the
composite is opaque, plus the face's and the blush's pixels next to it that have a
white's colour (within ``WHITE_REACH`` of the eye's size) or a lash's (within
``IRIS_OPEN``), plus, once the eye is found, whatever of theirs inside its outline is not
skin. Its pixels are classified by colour relative to the eye's own brightest pixel, so
that no palette is assumed (CIE Lab, OpenCV's 8-bit scale):

- *skin*: within ``SKIN_DELTA`` of the face skin's median colour: handed back to the
  face; *hair*: within ``HAIR_DELTA`` of the hair layers' colours (their whites and inks
  left out): handed back to the hair layer it touches, else drawn on the face;
- *white*: lightness at least ``WHITE_L`` of the brightest, chroma at most
  ``WHITE_CHROMA``, in pieces that lie around the iris; *dark*: lightness at most
  ``DARK_L`` of the brightest;
- *iris*: the one blob of what is neither white nor skin nor hair, found by an opening
  ``IRIS_OPEN`` of the eye's size wide (thin lash strokes that touch it fall away), then
  its convex hull with the pupil, the highlights on it (small white spots,
  ``HIGHLIGHT_SHARE``), its rim, and its shaded top under the lid (dark, but more
  colourful than the lash outside it by ``LASH_CHROMA``); dark ink crossing its upper
  half from outside is the lid;
- *lash*: the ink that touches the white or the iris, split into lower and upper at the
  middle of the white and iris; ink more than ``LASH_BAND`` of the eye's height above
  them that touches neither is a *brow*; the rest is hair.

A side is rebuilt only when an iris (``MIN_SHARE`` of the eye) and a white (as much,
and ``WHITE_PER_IRIS`` of the iris) lying on both sides of the iris are found;
otherwise it is left as the segmenter drew it and a note says why. The illustration is
unchanged at rest. Frames: boxes in canvas pixels; every mask is in the frame of the
work box (the eye layers' boxes grown by ``WORK_MARGIN``), so the cost follows the eyes'
size, not the canvas's.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from scipy import ndimage

from bunraku.decompose.crop import crop_to_alpha, place_on_canvas
from bunraku.decompose.fill import fill_hidden
from bunraku.decompose.stack import LayerStack, StackLayer

__all__ = ["assemble_eyes"]

#: Colour thresholds (Lab; lightness as a fraction of the eye's brightest pixel), set by
#: looking at the built-in example and four held-out characters' eyes (docs/stage1.md).
SKIN_DELTA = 8.0
WHITE_L = 0.75
WHITE_CHROMA = 12.0
DARK_L = 0.42
#: The iris and the white each at least this share of the eye region...
MIN_SHARE = 0.05
#: ... and the white at least this much of the iris's area.
WHITE_PER_IRIS = 0.25
#: The iris opening's radius, as a fraction of the square root of the eye's area.
IRIS_OPEN = 0.12
#: A white spot on the iris up to this share of the eye's white is a highlight.
HIGHLIGHT_SHARE = 0.1
#: Ink more than this fraction of the eye's height above its top is not a lid.
LASH_BAND = 0.3
#: Dark pixels over the iris more colourful than the lash outside it by this much
#: (Lab chroma) are the iris's own shading.
LASH_CHROMA = 10.0
#: An eye region smaller than this (canvas pixels) is left alone.
MIN_EYE_PX = 60
#: White around the eye layers joins the eye as far as this fraction of the eye's size.
WHITE_REACH = 0.35
#: Eye pixels within this Lab distance of a hair colour (``HAIR_SAMPLES`` of them) are hair.
HAIR_DELTA = 8.0
HAIR_SAMPLES = 2000
#: The face skin is completed this far (px) around the eye region too.
FACE_GROW_PX = 2
#: A rebuilt layer continues this far (px) under the lash in front of it.
EXTEND_PX = 2
#: The work box: the eye layers' boxes grown by this fraction of their size.
WORK_MARGIN = 0.5


def _lab(rgb: np.ndarray) -> np.ndarray:
    lab = cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8).reshape(-1, 1, 3), cv2.COLOR_RGB2LAB)
    return lab.reshape(-1, 3).astype(np.float64)


def _hull(mask: np.ndarray) -> np.ndarray:
    out = np.zeros(mask.shape, np.uint8)
    pts = cv2.findNonZero(mask.astype(np.uint8))
    if pts is not None:
        cv2.fillConvexPoly(out, cv2.convexHull(pts), 1)
    return out > 0


def _grown(mask: np.ndarray, px: int) -> np.ndarray:
    """``mask`` grown by ``px`` (Euclidean distance, OpenCV's exact transform: the cost
    does not grow with ``px``)."""
    if not mask.any():
        return mask.copy()
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist <= px


def _largest(mask: np.ndarray) -> np.ndarray:
    lab, n = ndimage.label(mask, np.ones((3, 3)))
    if n == 0:
        return mask & False
    sizes = np.bincount(lab.ravel())[1:]
    return lab == 1 + int(np.argmax(sizes))


def _classify(image: np.ndarray, eye: np.ndarray, skin_lab: np.ndarray | None, hairlike: np.ndarray):
    """((white, iris, lash, brow, skin, hair) masks of one eye region, ""), or
    (None, the reason it has none). ``hairlike``: the region's pixels of the hair's
    colours."""
    lab = np.zeros(eye.shape + (3,))
    lab[eye] = _lab(image[eye])
    light, chroma = lab[..., 0], np.hypot(lab[..., 1] - 128.0, lab[..., 2] - 128.0)
    top = float(np.quantile(light[eye], 0.98))
    skin = np.zeros_like(eye)
    if skin_lab is not None:
        skin = eye & (np.linalg.norm(lab - skin_lab, axis=-1) <= SKIN_DELTA)
    white = eye & ~skin & ~hairlike & (light >= WHITE_L * top) & (chroma <= WHITE_CHROMA)
    dark = eye & ~skin & (light <= DARK_L * top)
    rest = eye & ~skin & ~white & ~hairlike
    # the iris is the one blob of the non-white pixels: an opening as wide as a fraction
    # of the eye removes the thin lash strokes that touch it and keeps the disc
    r = max(2, int(round(IRIS_OPEN * np.sqrt(eye.sum()))))
    core = cv2.distanceTransform(rest.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) > r
    blob = _largest(_grown(core, r) & rest)
    if blob.sum() < MIN_SHARE * eye.sum():
        return None, "no iris found"
    inside = _hull(blob) & eye & ~skin
    # a highlight is a small white spot mostly on the disc (the opening shaved the rim
    # that held it): it is the iris's
    near = _grown(inside, r)
    spots, n = ndimage.label(white & ~inside, np.ones((3, 3)))
    if n:
        size = np.bincount(spots.ravel(), minlength=n + 1)
        on = np.bincount(spots[near].ravel(), minlength=n + 1)
        keep = (on >= 0.5 * size) & (size <= HIGHLIGHT_SHARE * white.sum())
        keep[0] = False
        inside |= keep[spots]
    dlab, _ = ndimage.label(dark, np.ones((3, 3)))
    crossing = np.unique(dlab[dark & ~inside])
    # pupil and highlights in; an upper lid crossing the iris's top out (its lower half
    # keeps its dark rim even where the lower lash touches it)
    upper = (np.arange(eye.shape[0]) < np.nonzero(blob)[0].mean())[:, None]
    lid = np.isin(dlab, crossing[crossing > 0]) & upper
    iris = inside & ~lid
    if (dark & ~inside).any():
        # ink is as grey as the lash outside the iris; what is more colourful and joins
        # the iris (its shaded top, under the lid) is the iris's own
        tinted = rest & (chroma > np.median(chroma[dark & ~inside]) + LASH_CHROMA)
        tl, _ = ndimage.label(tinted & ~iris, np.ones((3, 3)))
        joined = np.unique(tl[ndimage.binary_dilation(iris) & (tl > 0)])
        iris |= np.isin(tl, joined[joined > 0])
    # the iris's own rim, lighter or darker than its core, stays with it
    rim = rest & ~iris & ~dark & ndimage.binary_dilation(iris, iterations=2)
    iris |= rim
    ink = rest & ~iris
    # the white is what lies around the iris: specks elsewhere (a highlight in the hair)
    # go back to the ink
    wl, n = ndimage.label(white & ~iris, np.ones((3, 3)))
    touching = np.unique(wl[ndimage.binary_dilation(iris, iterations=r) & (wl > 0)])
    white = np.isin(wl, touching[touching > 0])
    ink |= (wl > 0) & ~white
    if white.sum() < max(MIN_SHARE * eye.sum(), WHITE_PER_IRIS * iris.sum()):
        return None, "no eye white found"
    cx = np.nonzero(iris)[1].mean()
    wx = np.nonzero(white)[1]
    if not ((wx < cx).any() and (wx > cx).any()):  # an eye white lies either side of the iris
        return None, "no eye white either side of the iris"
    # the lids are the ink that touches the white or the iris; ink well above them that
    # does not is a brow; the rest of the region (hair the segmenter put in the eye, and
    # its outlines) stays hair
    ys = np.nonzero(white | iris)[0]
    above = (np.arange(eye.shape[0]) < ys.min() - LASH_BAND * (ys.max() - ys.min()))[:, None]
    il, _ = ndimage.label(ink, np.ones((3, 3)))
    touch = np.unique(il[ndimage.binary_dilation(white | iris, iterations=2) & (il > 0)])
    lid = np.isin(il, touch[touch > 0])
    lash = lid & ~above
    brow = ink & ~lid & above
    hair = eye & ~skin & ~(white | iris | lash | brow)
    return (white, iris, lash, brow, skin, hair), ""


def _hair_colours(image: np.ndarray, hair: np.ndarray) -> np.ndarray:
    """(K, 3) Lab colours of the visible hair (at most ``HAIR_SAMPLES``, evenly strided:
    deterministic), its whites and inks left out: they are what an eye is drawn with."""
    if not hair.any():
        return np.zeros((0, 3))
    lab = _lab(image[hair])
    chroma = np.hypot(lab[:, 1] - 128.0, lab[:, 2] - 128.0)
    keep = ~((lab[:, 0] >= WHITE_L * 255.0) & (chroma <= WHITE_CHROMA)) & (lab[:, 0] > DARK_L * 255.0)
    lab = lab[keep]
    return lab[:: max(1, len(lab) // HAIR_SAMPLES)]


def _like(image: np.ndarray, where: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """Mask: pixels of ``where`` within ``HAIR_DELTA`` (Lab) of one of ``colours``."""
    out = np.zeros(where.shape, bool)
    if len(colours) and where.any():
        from scipy.spatial import cKDTree

        d, _ = cKDTree(colours).query(_lab(image[where]), k=1)
        out[where] = d <= HAIR_DELTA
    return out


def _rgba(image: np.ndarray, alpha: np.ndarray, known: np.ndarray) -> np.ndarray:
    """(H, W, 4) uint8: opaque on ``alpha``, ``image`` where ``known``, pull-push filled
    on the rest of ``alpha`` (``fill.fill_hidden``)."""
    out = np.zeros(image.shape[:2] + (4,), np.uint8)
    out[..., :3] = fill_hidden(image, known, alpha)
    out[alpha, 3] = 255
    return out


def _layer(like: StackLayer, name: str, cls: str, rgba: np.ndarray, x0: int, y0: int) -> StackLayer | None:
    """A layer like ``like`` from ``rgba`` whose top-left pixel is canvas pixel (x0, y0)."""
    cropped = crop_to_alpha(rgba, x0, y0)
    if cropped is None:
        return None
    tex, box = cropped
    return dataclasses.replace(like, name=name, cls=cls, texture=tex, box=box, masks=())


def _patched(layer: StackLayer, plane: np.ndarray, x0: int, y0: int) -> StackLayer | None:
    """``layer`` with the part of it inside the work box (top-left at canvas pixel
    (x0, y0)) replaced by ``plane`` (that box's RGBA): its art outside the box is kept."""
    x, y, w, h = layer.box
    bh, bw = plane.shape[:2]
    ux, uy = min(x, x0), min(y, y0)
    out = np.zeros((max(y + h, y0 + bh) - uy, max(x + w, x0 + bw) - ux, 4), np.uint8)
    out[y - uy:y - uy + h, x - ux:x - ux + w] = layer.texture
    out[y0 - uy:y0 - uy + bh, x0 - ux:x0 - ux + bw] = plane
    cropped = crop_to_alpha(out, ux, uy)
    if cropped is None:
        return None
    return dataclasses.replace(layer, texture=cropped[0], box=cropped[1])


def _work_box(layers: list[StackLayer], which: list[int], width: int, height: int) -> tuple[int, int, int, int]:
    """(x0, y0, w, h) canvas pixels: the boxes of layers ``which`` grown by
    ``WORK_MARGIN`` of their size, within the canvas. Everything is done in it, so the
    cost follows the eyes' size, not the canvas's."""
    x0 = min(layers[i].box[0] for i in which)
    y0 = min(layers[i].box[1] for i in which)
    x1 = max(layers[i].box[0] + layers[i].box[2] for i in which)
    y1 = max(layers[i].box[1] + layers[i].box[3] for i in which)
    m = max(8, int(WORK_MARGIN * max(x1 - x0, y1 - y0)))
    x0, y0, x1, y1 = max(0, x0 - m), max(0, y0 - m), min(width, x1 + m), min(height, y1 + m)
    return x0, y0, max(1, x1 - x0), max(1, y1 - y0)


def assemble_eyes(stack: LayerStack) -> tuple[LayerStack, list[str]]:
    """``stack`` with each side's eye layers rebuilt as white, iris, lower and upper lash
    (module docstring) and the face skin completed under them; notes for the user. A
    stack with clipping masks, without a face skin layer or without eye layers comes
    back unchanged."""
    layers = stack.layers
    faces = [i for i, l in enumerate(layers) if l.cls == "face/skin"]
    eyes = [i for i, l in enumerate(layers) if l.cls.startswith(("eyes/white_", "eyes/iris_", "eyes/lash_"))]
    if not faces or not eyes or any(l.masks for l in layers):
        return stack, []
    bx, by, w, h = _work_box(layers, eyes, stack.width, stack.height)
    planes = [place_on_canvas(l.texture, (l.box[0] - bx, l.box[1] - by, l.box[2], l.box[3]), w, h)
              for l in layers]
    image = np.zeros((h, w, 3), np.float32)
    cover = np.zeros((h, w), np.float32)
    owner = np.full((h, w), -1)
    for i, p in enumerate(planes):
        if not p[..., 3].any():
            continue
        a = p[..., 3].astype(np.float32) / 255.0
        image = p[..., :3] * a[..., None] + image * (1.0 - a[..., None])
        cover = a + cover * (1.0 - a)
        owner[a >= 0.5] = i
    image = np.round(image).clip(0, 255).astype(np.uint8)
    opaque = cover >= 0.99
    face = faces[int(np.argmax([(owner == i).sum() for i in faces]))]
    face_vis = (owner == face) & opaque
    if not face_vis.any():
        return stack, []
    skin_lab = np.median(_lab(image[face_vis]), axis=0) if face_vis.sum() >= MIN_EYE_PX else None
    hair = _hair_colours(image, opaque & np.isin(owner, [i for i, l in enumerate(layers) if l.cls.startswith("hair/")]))
    notes: list[str] = []
    out = list(layers)
    facial = [i for i, l in enumerate(layers) if l.cls in ("face/skin", "face/cheek")]
    known = face_vis.copy()  # visible skin: what the face's fill is pulled from
    if skin_lab is not None:  # (of the skin's colour: not a fringe the segmenter gave the face)
        fy, fx = np.nonzero(face_vis)
        known[fy, fx] = np.linalg.norm(_lab(image[face_vis]) - skin_lab, axis=-1) <= 2 * SKIN_DELTA
    repaint = np.zeros((h, w), bool)  # where the face is painted anew, under the eyes
    taken = np.zeros((h, w), bool)  # face pixels that were the eyes'
    strands = np.zeros((h, w), bool)  # hair the segmenter put in the eyes
    for side, word in (("l", "left"), ("r", "right")):
        mine = [i for i, l in enumerate(layers) if l.cls in (f"eyes/white_{side}", f"eyes/iris_{side}", f"eyes/lash_{side}")]
        if not mine:
            continue
        eye = np.isin(owner, mine) & opaque
        if eye.sum() < MIN_EYE_PX:
            continue
        # what the segmenter gave the face around the eye (a white's lower rim, a lash's
        # end) belongs to the eye when it has a white's or a lash's colour
        # (a white as far as a third of the eye's size, ink only close by: a strand of
        # hair drawn on the face is not a lid)
        size = np.sqrt(eye.sum())
        hull = _hull(eye)
        top = float(np.quantile(_lab(image[eye])[:, 0], 0.98))
        for reach, want in ((WHITE_REACH, "white"), (IRIS_OPEN, "ink")):
            around = _grown(hull, max(FACE_GROW_PX, int(round(reach * size)))) & ~eye & opaque & np.isin(owner, facial)
            if not around.any():
                continue
            lab = _lab(image[around])
            light, chroma = lab[:, 0], np.hypot(lab[:, 1] - 128.0, lab[:, 2] - 128.0)
            if want == "white":
                pick = (light >= WHITE_L * max(top, float(light.max()))) & (chroma <= WHITE_CHROMA)
            else:
                pick = light <= DARK_L * top
            ay, ax = np.nonzero(around)
            eye[ay[pick], ax[pick]] = True
        parts, why = _classify(image, eye, skin_lab, _like(image, eye, hair))
        if parts is not None and skin_lab is not None:
            # inside the eye's outline whatever the face holds that is not skin (a shaded
            # white, the lid's soft edge) is the eye's too: one more pass with it
            outline = _hull(parts[0] | parts[1] | parts[2]) & ~eye & opaque & np.isin(owner, facial)
            oy, ox = np.nonzero(outline)
            far = np.linalg.norm(_lab(image[outline]) - skin_lab, axis=-1) > SKIN_DELTA if len(oy) else []
            if len(oy) and np.any(far):
                eye[oy[far], ox[far]] = True
                parts, why = _classify(image, eye, skin_lab, _like(image, eye, hair))
        if parts is None:
            notes.append(f"{word} eye: {why} in its pixels; its layers are kept as segmented")
            continue
        white, iris, lash, brow, skin, strand = parts
        ys = np.nonzero(white | iris)[0]
        upper = (np.arange(h) < (ys.min() + ys.max()) / 2.0)[:, None]
        ids = {id(layers[i]) for i in mine}
        idx = [k for k, l in enumerate(out) if id(l) in ids]  # where they are in the stack so far
        like = out[idx[-1]]
        # each layer continues a little under the ink in front of it, so that no seam of
        # the one behind shows between soft edges
        under = ndimage.binary_dilation(white | iris, iterations=EXTEND_PX) & lash
        iris_under = ndimage.binary_dilation(iris, iterations=EXTEND_PX) & lash
        made = [(f"eye white ({word})", f"eyes/white_{side}", white | iris | under, white),
                (f"iris ({word})", f"eyes/iris_{side}", iris | iris_under, iris),
                (f"lower lash ({word})", f"eyes/lash_{side}", lash & ~upper, lash & ~upper),
                (f"upper lash ({word})", f"eyes/lash_{side}", lash & upper, lash & upper),
                (f"brow ({word})", f"eyes/brow_{side}", brow, brow)]
        new = [_layer(like, name, cls, _rgba(image, alpha, known_px), bx, by) for name, cls, alpha, known_px in made]
        strands |= strand
        at = idx[-1] - (len(idx) - 1)
        out = [l for i, l in enumerate(out) if i not in idx]
        out[at:at] = [n for n in new if n is not None]
        known |= skin
        taken |= eye & ~skin
        repaint |= _grown(_hull(eye), FACE_GROW_PX) & (cover > 0)
    if not repaint.any():
        return stack, notes
    known &= ~taken
    face_rgba = planes[face].copy()
    fill = _rgba(image, repaint | known, known)
    repaint &= ~(face_vis & ~taken)  # what shows of the face at rest stays as it is
    face_rgba[repaint] = fill[repaint]
    swap = {}
    for i in facial:  # a blush, or another piece of skin, gives up the eye pixels the
        if i != face:  # segmenter put in it and what it guessed under the eye
            rgba = planes[i].copy()
            rgba[taken | (repaint & (owner != i))] = 0
            swap[id(layers[i])] = _patched(layers[i], rgba, bx, by)
    grown, loose = _give_back_hair(image, strands, np.where(opaque, owner, -1), layers, planes)
    for i, rgba in grown.items():
        swap[id(layers[i])] = _patched(layers[i], rgba, bx, by)
    face_rgba[loose, :3], face_rgba[loose, 3] = image[loose], 255  # drawn on the face, then
    swap[id(layers[face])] = _patched(layers[face], face_rgba, bx, by)
    out = [swap.get(id(l), l) for l in out]
    out = [l for l in out if l is not None]
    return dataclasses.replace(stack, layers=out), notes


def _give_back_hair(image, strands, owner, layers, planes) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """({hair layer index: its work-box RGBA with the pieces of ``strands`` it touches
    most added}, the pieces that touch no hair layer): a lock the segmenter put in an
    eye moves with that lock again. Work-box frame."""
    hair = [i for i, l in enumerate(layers) if l.cls.startswith("hair/") and l.cls != "hair/back"]
    pieces, n = ndimage.label(strands, np.ones((3, 3)))
    rest = np.zeros(strands.shape, bool)
    grown: dict[int, np.ndarray] = {}
    h, w = strands.shape
    for k, (sy, sx) in enumerate(ndimage.find_objects(pieces), start=1):
        # each piece in its own box, 2 px around it: the ring it touches
        ys = slice(max(sy.start - 2, 0), min(sy.stop + 2, h))
        xs = slice(max(sx.start - 2, 0), min(sx.stop + 2, w))
        piece = pieces[ys, xs] == k
        ring = cv2.dilate(piece.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~piece
        touched = np.bincount(owner[ys, xs][ring] + 1, minlength=len(layers) + 1)[1:]
        counts = [int(touched[i]) for i in hair]
        if not counts or max(counts) == 0:
            rest[ys, xs] |= piece
            continue
        i = hair[int(np.argmax(counts))]
        grown.setdefault(i, planes[i].copy())
        grown[i][ys, xs][piece, :3], grown[i][ys, xs][piece, 3] = image[ys, xs][piece], 255
    return grown, rest
