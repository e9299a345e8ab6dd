"""The label a layer's names give, where they parse: the PSD rules
(``bunraku.decompose.names``) on its name and group, or the importer's rules
(``bunraku.corpus.taxonomy_rules``) on its drawable id and part."""

from __future__ import annotations

from bunraku.rig.model import Layer


def name_parses(layer: Layer, canvas_width: int) -> bool:
    """Whether any name rule matches the layer's name or part."""
    from bunraku.corpus.taxonomy_rules import classify as by_id
    from bunraku.decompose.names import classify as by_name

    cx = layer.box[0] + layer.box[2] / 2.0
    if by_name([layer.name, layer.part], cx, canvas_width).recognised:
        return True
    return by_id([("id", layer.name), ("part", layer.part)], None).by != "fallback"


def name_label(layer: Layer, canvas_width: int) -> str | None:
    """The layer's stored subclass when its names parse (the importer's or the PSD
    reader's reading of them, or a user's edit), else None."""
    return layer.cls if name_parses(layer, canvas_width) else None
