"""``--layer SELECTOR``: which layers an edit touches.

A selector is a layer id, a layer name, or a taxonomy class (``torso``) or subclass
(``torso/garment``); see ``bunraku.rig.taxonomy``. Every form that applies is taken, so a
selector that is both a layer's name and a class selects the union.
"""

from __future__ import annotations

from bunraku.errors import UserError
from bunraku.rig import Rig
from bunraku.rig.taxonomy import CLASSES, SUBCLASSES, matches


def is_taxonomy_selector(selector: str) -> bool:
    return selector in CLASSES or selector in SUBCLASSES


def select_layers(rig: Rig, selectors: list[str], where: str = "the rig") -> list[int]:
    """Indices (back to front, without repeats) of the layers any selector picks.

    Raises UserError for a selector that is neither an id, a name nor a taxonomy class
    (an unknown layer), and for a taxonomy selector no layer of ``rig`` belongs to."""
    if not selectors:
        raise UserError("--layer: give at least one layer (an id, a name, or a class such as torso/garment)")
    picked: set[int] = set()
    for sel in selectors:
        hits = {
            i for i, l in enumerate(rig.layers)
            if l.id == sel or l.name == sel or (is_taxonomy_selector(sel) and matches(l.cls, sel))
        }
        if not hits:
            if is_taxonomy_selector(sel):
                raise UserError(f"--layer {sel!r}: no layer of {where} belongs to this taxonomy class")
            raise UserError(
                f"--layer {sel!r}: {where} has no layer with this id or name, and it is not a "
                f"taxonomy class (e.g. torso or torso/garment)"
            )
        picked |= hits
    return sorted(picked)
