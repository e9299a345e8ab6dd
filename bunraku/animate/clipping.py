"""Clipping masks for a made rig, from its layers' classes: the iris (and the highlights
the taxonomy files with it) of each eye is drawn only inside that eye's whites.

This is what an artist's rig does so that a blink hides the iris under the lid and a gaze
never takes it past the eye's outline. A layered input (a PSD, PNG folder or Stage 1
stack) brings no masks of its own, so they are made here:

- ``eyes/iris_{s}`` layers are clipped to the union of the ``eyes/white_{s}`` layers of
  the same side ``s``;
- only where the clip costs nothing at rest: the iris alpha that lies outside the whites
  at rest (canvas pixels, each texture at its ``box``) must be at most ``MAX_LOST`` of
  its total, so art drawn past the white (an iris over the lash line, a white that
  misses the iris) is left unclipped and the rest pose is unchanged;
- layers that already have masks, and rigs whose input brought masks, are left as they
  are; an iris with no eye white on its side is left unclipped, and a note says so (its
  blink is then the model's, ``bunraku.animate.closure``).

The mouth's interior, teeth and tongue share one class (``mouth/inner``): where a rig
has several such layers, the largest (the interior, by rest alpha) is the mask and the
others (teeth, tongue) are clipped to it on the same terms (``with_mouth_masks``), so
that a closing mouth hides them with the interior. ``with_made_masks`` does both.
"""

from __future__ import annotations

import dataclasses

from bunraku.rig.model import Layer, Rig, rest_uncovered

__all__ = ["MAX_LOST", "lost_fraction", "with_eye_masks", "with_made_masks", "with_mouth_masks"]

#: At most this fraction of an iris layer's rest alpha may fall outside its eye's whites.
MAX_LOST = 0.03


def lost_fraction(layer: Layer, masks: list[Layer]) -> float:
    """The fraction of ``layer``'s rest alpha outside the union of ``masks``' rest alpha."""
    alpha = layer.texture[..., 3] / 255.0
    total = float(alpha.sum())
    return float((alpha * rest_uncovered(masks, layer.box)).sum() / total) if total > 0 else 0.0


def with_eye_masks(rig: Rig) -> tuple[Rig, list[str]]:
    """``rig`` with each eye's iris layers clipped to that eye's whites (see the module
    docstring), and one note per iris layer left unclipped because the clip would cut
    its rest art. A rig that has any mask already is returned as it is."""
    if any(l.masks for l in rig.layers):
        return rig, []
    layers = list(rig.layers)
    notes = []
    for side in ("l", "r"):
        whites = [l for l in layers if l.cls == f"eyes/white_{side}"]
        if not whites:
            irises = [l.name for l in layers if l.cls == f"eyes/iris_{side}"]
            if irises:
                notes.append(f"layer {irises[0]!r}: no eye white on that side to clip it to; the iris is "
                             "not clipped and the blink is left to the model")
            continue
        for i, l in enumerate(layers):
            if l.cls != f"eyes/iris_{side}":
                continue
            lost = lost_fraction(l, whites)
            if lost > MAX_LOST:
                notes.append(f"layer {l.name!r}: {lost:.0%} of it lies outside the eye white, left unclipped")
                continue
            layers[i] = dataclasses.replace(l, masks=tuple(w.id for w in whites))
    return dataclasses.replace(rig, layers=layers), notes


def with_mouth_masks(rig: Rig) -> tuple[Rig, list[str]]:
    """``rig`` with its smaller ``mouth/inner`` layers (teeth, tongue) clipped to the
    largest one (the interior; see the module docstring), and one note per layer left
    unclipped because the clip would cut its rest art. A rig that has any mask already is
    returned as it is."""
    if any(l.masks for l in rig.layers):
        return rig, []
    inner = [i for i, l in enumerate(rig.layers) if l.cls == "mouth/inner"]
    if len(inner) < 2:
        return rig, []
    layers = list(rig.layers)
    base = max(inner, key=lambda i: float(layers[i].texture[..., 3].sum()))
    notes = []
    for i in inner:
        if i == base:
            continue
        lost = lost_fraction(layers[i], [layers[base]])
        if lost > MAX_LOST:
            notes.append(f"layer {layers[i].name!r}: {lost:.0%} of it lies outside the mouth's interior, left unclipped")
            continue
        layers[i] = dataclasses.replace(layers[i], masks=(layers[base].id,))
    return dataclasses.replace(rig, layers=layers), notes


def with_made_masks(rig: Rig) -> tuple[Rig, list[str]]:
    """``with_eye_masks`` and ``with_mouth_masks`` on a rig that brought no masks of its
    own; the notes of both."""
    if any(l.masks for l in rig.layers):
        return rig, []
    eyes, notes = with_eye_masks(rig)
    mouth, mouth_notes = with_mouth_masks(rig)  # disjoint layers: eye classes, mouth/inner
    layers = [e if e.masks else m for e, m in zip(eyes.layers, mouth.layers)]
    return dataclasses.replace(rig, layers=layers), notes + mouth_notes
