"""The paper's 8-class layer taxonomy and the 32 subclasses Bunraku uses.

A layer's ``cls`` is always ``"<class>/<subclass>"`` (for example ``"eyes/iris_l"``).
``_l`` / ``_r`` are the character's left and right, which appear on the *viewer's* right
and left respectively (Live2D convention: ``ParamEyeLOpen`` closes the eye on screen
right).
"""

from __future__ import annotations

CLASSES: tuple[str, ...] = (
    "hair",
    "face",
    "eyes",
    "mouth",
    "head_accessory",
    "torso",
    "arms",
    "lower_body",
)

# Subclass -> one-line description. Order is stable: it is an index for learned models.
SUBCLASSES: dict[str, str] = {
    "hair/front": "bangs and any hair drawn in front of the face",
    "hair/side_l": "side lock on the character's left",
    "hair/side_r": "side lock on the character's right",
    "hair/back": "hair drawn behind the head and body",
    "hair/tail": "ponytails, twin-tails, braids and other long detached locks",
    "face/skin": "face and head skin",
    "face/ear_l": "left ear",
    "face/ear_r": "right ear",
    "face/cheek": "blush, cheek shading, nose and other marks on the face",
    "eyes/white_l": "left eye white",
    "eyes/white_r": "right eye white",
    "eyes/iris_l": "left iris and pupil, highlights included",
    "eyes/iris_r": "right iris and pupil, highlights included",
    "eyes/lash_l": "left upper and lower lash line, eyelid",
    "eyes/lash_r": "right upper and lower lash line, eyelid",
    "eyes/brow_l": "left eyebrow",
    "eyes/brow_r": "right eyebrow",
    "mouth/lips": "lips and the mouth outline",
    "mouth/inner": "mouth interior, teeth and tongue",
    "head_accessory/hat": "hats, hoods, helmets",
    "head_accessory/ornament": "ribbons, hairpins, horns, animal ears, halos",
    "torso/neck": "neck skin",
    "torso/body": "bare torso skin",
    "torso/garment": "clothing on the torso (shirt, jacket, dress top)",
    "torso/accessory": "ties, necklaces, collars, bags, wings and other attachments",
    "arms/upper_l": "left arm (sleeve and skin above the hand)",
    "arms/upper_r": "right arm (sleeve and skin above the hand)",
    "arms/hand_l": "left hand",
    "arms/hand_r": "right hand",
    "lower_body/skirt": "skirts, shorts, trousers seen as one garment",
    "lower_body/leg_l": "left leg and foot",
    "lower_body/leg_r": "right leg and foot",
}

assert len(SUBCLASSES) == 32
assert all(s.split("/")[0] in CLASSES for s in SUBCLASSES)

SUBCLASS_IDS: tuple[str, ...] = tuple(SUBCLASSES)


def class_of(subclass: str) -> str:
    """The coarse class (``"eyes"``) of a subclass id (``"eyes/iris_l"``)."""
    if subclass not in SUBCLASSES:
        raise ValueError(f"unknown taxonomy subclass {subclass!r}")
    return subclass.split("/", 1)[0]


def mirror_subclass(subclass: str) -> str:
    """The subclass a left-right mirror maps to (``eyes/iris_l`` <-> ``eyes/iris_r``)."""
    if subclass.endswith("_l"):
        return subclass[:-2] + "_r"
    if subclass.endswith("_r"):
        return subclass[:-2] + "_l"
    return subclass


def matches(subclass: str, selector: str) -> bool:
    """Whether a layer of ``subclass`` matches ``selector`` (a class or a full subclass)."""
    return subclass == selector or class_of(subclass) == selector
