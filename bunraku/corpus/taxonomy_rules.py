"""Taxonomy subclasses for imported drawables, from their ids, names and parts.

Rules (``docs/corpus-import.md`` lists them with their measured hit rates):

1. The texts consulted, most specific first: the drawable's id, its part's id and
   display name, then each ancestor part's id and name. Ids are split into words at
   underscores, dots, digits and camel-case humps (``PartArmLA`` -> ``part arm la``,
   ``D_EYE_BALL.00`` -> ``d eye ball 00``); Japanese and Chinese names are matched by
   characters.
2. In each text, the first rule of :data:`RULES` whose pattern matches gives the
   subclass (the order matters: ``eye ball`` before ``eye``, animal ears before ears,
   ``手臂`` before ``手``). The first text with a match decides.
3. The side of a ``_l`` / ``_r`` subclass comes from a side word in any consulted text
   (``l``, ``left``, ``左``, and ``la`` / ``lb`` variants; likewise right) — Live2D names
   sides from the character's point of view, as the taxonomy does. Without one, the side
   is *guessed* from position: a drawable whose rest centre lies on the viewer's right of
   its reference is the character's left; the reference is its part's centre when the
   part spans both sides of the character (both eyes), else the character's centre (the
   median drawable centre; the importer computes it).
4. ``eye`` without a finer word (Cubism 2's ``D_EYE.NN``) is split by colour, a guess:
   bright, unsaturated art is the eye white, anything else the lash line.
5. Nothing matched: ``torso/accessory`` (effects, backgrounds, props), a guess.

Every decision is returned with how it was made, so the importer can count guesses.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from bunraku.rig.taxonomy import SUBCLASSES

# (pattern, subclass stem). A stem ending in "_" takes a side (``eyes/iris_`` -> ``_l``).
RULES: tuple[tuple[str, str], ...] = (
    (r"\bbrows?\b|eyebrow|\bmayu|眉|まゆ", "eyes/brow_"),
    (r"eye ?balls?|\biris|\bpupil|hitomi|medama|highlight|瞳|目玉|眼珠|瞳孔|ハイライト|高光", "eyes/iris_"),
    (r"white ?eye|eye ?white|shirome|白目|眼白", "eyes/white_"),
    (r"lash|eye ?lid|\blid\b|matsuge|mabuta|まつ毛|まつげ|睫毛|まぶた|瞼|眼睑|眼皮", "eyes/lash_"),
    (r"\beyes?\b|\bme\b|目|眼", "eyes/"),
    (r"teeth|tooth|tongue|mouth ?in|inner ?mouth|口内|口の中|歯|舌|牙", "mouth/inner"),
    (r"mouth|\blips?\b|kuchi|口|唇|嘴", "mouth/lips"),
    (r"cheek|blush|hoho|\btere\b|\bnose\b|face ?shadow|頬|ほほ|照れ|鼻|腮|脸红|红晕", "face/cheek"),
    (r"kemomimi|animal ?ears?|cat ?ears?|dog ?ears?|獣耳|猫耳|けもみみ|兽耳|猫耳", "head_accessory/ornament"),
    (r"\bears?\b|\bmimi\b|耳", "face/ear_"),
    (r"\bhats?\b|\bcaps?\b|helmet|boushi|帽|头盔|兜", "head_accessory/hat"),
    (
        r"ribbon|hair ?pin|hair ?clip|\bhorns?\b|\bhalo\b|kazari|tiara|crown|ornament|"
        r"リボン|髪飾り|飾り|ヘアピン|角|发饰|蝴蝶结|头饰|发夹|发卡",
        "head_accessory/ornament",
    ),
    (r"bangs?\b|maegami|前髪|刘海|前发|hair ?front|front ?hair", "hair/front"),
    (r"(hair|kami|髪|发).*(tail|twin|pony|braid)|twin ?tail|pony ?tail|braid|テール|ツイン|おさげ|三つ編み|马尾|辫", "hair/tail"),
    (r"(hair|kami).*(side|yoko)|(side|yoko).*(hair|kami)|横髪|サイド|侧发|鬓", "hair/side_"),
    (r"(hair|kami).*(back|ushiro)|(back|ushiro).*(hair|kami)|後ろ髪|後髪|うしろ髪|后发", "hair/back"),
    (r"\bhair\b|\bkami\b|髪|头发|发", "hair/front"),
    (r"\bneck\b|kubi|首(?!輪)|脖", "torso/neck"),
    (r"手臂|胳膊|\barms?\b|\bude\b|sleeve|shoulder|腕|臂|袖|肩", "arms/upper_"),
    (r"\bhands?\b|finger|\bte\b|手|指", "arms/hand_"),
    (r"skirt|shorts|pants|trousers|スカート|ズボン|裙|裤|腰", "lower_body/skirt"),
    (r"\blegs?\b|\bfoot\b|\bfeet\b|shoes?|boots?|socks?|knee|\bashi\b|脚|足|腿|靴|鞋|ソックス|袜", "lower_body/leg_"),
    (
        r"cloth|uniform|shirt|jacket|\bcoat\b|dress|robe|hoodie|\bvest\b|pajama|collar|"
        r"\bfuku\b|服|衣|制服|パジャマ|ローブ|パーカー|襟|外套",
        "torso/garment",
    ),
    (
        r"\bties?\b|necklace|\bbags?\b|wings?\b|\btail\b|\bbell\b|badge|strap|wand|staff|sword|"
        r"ネクタイ|首輪|鞄|翼|羽|尻尾|杖|领带|项链|翅膀|尾巴",
        "torso/accessory",
    ),
    (r"\bface\b|\bkao\b|\bhead\b|\bskin\b|顔|頭|脸|头", "face/skin"),
    (r"\bbody\b|karada|torso|chest|\bbust\b|体|身体|胸|躯", "torso/body"),
)
FALLBACK = "torso/accessory"

_COMPILED = tuple((re.compile(p), s) for p, s in RULES)
_LEFT = re.compile(r"\b(l|left|l[a-d0-9])\b|左")
_RIGHT = re.compile(r"\b(r|right|r[a-d0-9])\b|右")
_CAMEL = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+|[^\x00-\x7f]+")


def words(text: str) -> str:
    """``PartArmLA`` -> ``part arm la``; ``D_EYE_BALL.00`` -> ``d eye ball 00``."""
    return " ".join(t.lower() for t in _CAMEL.findall(text or ""))


@dataclass
class Decision:
    subclass: str
    by: str  # "id" | "part" | "ancestor" | "fallback"
    side_by: str = ""  # "name" | "position" | "" (no side needed)
    colour_guess: bool = False


def side_word(texts: list[str]) -> str:
    """"l", "r" or "" from the first text that names exactly one side."""
    for t in texts:
        l, r = bool(_LEFT.search(t)), bool(_RIGHT.search(t))
        if l != r:
            return "l" if l else "r"
    return ""


def _eye_by_colour(texture: np.ndarray | None) -> tuple[str, bool]:
    if texture is None:
        return "eyes/lash_", True
    a = texture[..., 3] > 127
    if not a.any():
        return "eyes/lash_", True
    rgb = texture[..., :3][a].astype(np.float64) / 255.0
    lum = rgb.mean()
    sat = float((rgb.max(axis=1) - rgb.min(axis=1)).mean())
    return ("eyes/white_" if lum > 0.75 and sat < 0.2 else "eyes/lash_"), True


def classify(
    texts: list[tuple[str, str]],
    screen_right_of_part: bool | None,
    texture: np.ndarray | None = None,
) -> Decision:
    """The subclass of one drawable.

    texts: (origin, text) pairs, most specific first; origin is "id", "part" or
        "ancestor". screen_right_of_part: whether the drawable's rest centre lies right of
        its reference on screen (rule 3; None if unknown, then "_l" is taken).
    texture: the drawable's RGBA art, used only for rule 4.
    """
    norm = [(o, words(t) if t.isascii() else t.lower() + " " + words(t)) for o, t in texts if t]
    stem, by = FALLBACK, "fallback"
    for origin, t in norm:
        hit = next((s for rx, s in _COMPILED if rx.search(t)), None)
        if hit is not None:
            stem, by = hit, origin
            break
    colour = False
    if stem == "eyes/":
        stem, colour = _eye_by_colour(texture)
    if not stem.endswith("_"):
        return Decision(stem, by, "", colour)
    side = side_word([t for _, t in norm])
    side_by = "name"
    if not side:
        side_by = "position"
        side = "l" if (screen_right_of_part is None or screen_right_of_part) else "r"
    sub = stem + side
    assert sub in SUBCLASSES, sub
    return Decision(sub, by, side_by, colour)
