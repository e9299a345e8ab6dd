"""Which files are the same character, and which characters Live2D lists as its own
originals: the one table every split, pack and licence check reads.

All files of one character belong on one side of any train/test split; the shipped
weights train only on Live2D's original characters (``docs/corpus.md``).
"""

from __future__ import annotations

import re

# Characters that share art across files: a (lower-cased) name matching the pattern
# belongs to the group.
_FAMILIES: list[tuple[str, str]] = [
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

#: Groups of the characters Live2D lists as its own originals.
LIVE2D_ORIGINAL = frozenset({
    "haru", "hiyori", "mao", "mark", "rice", "wanko", "epsilon", "gantzert_felixander",
    "kei", "chitose", "haruto", "koharu", "hibiki", "hijiki", "izumi", "nito", "shizuku",
    "simple", "tsumiki",
})


def character_group(name: str) -> str:
    """The same-character group of a model name or sample folder (``haru02`` -> ``haru``,
    ``Mao_sdk4`` -> ``mao``); names in no listed family are their own group (lower-cased,
    version suffixes dropped)."""
    n = name.strip().lower()
    n = re.sub(r"\.(model3?|moc3?)(\.json)?$", "", n)
    for pat, group in _FAMILIES:
        if re.search(pat, n):
            return group
    return re.sub(r"(_illust|_t\d+|_v\d+|\d+_\d+)$", "", n)


def licence_category(group: str) -> str:
    """``"live2d-original"`` for a group in ``LIVE2D_ORIGINAL``, else ``"third-party"``."""
    return "live2d-original" if group in LIVE2D_ORIGINAL else "third-party"
