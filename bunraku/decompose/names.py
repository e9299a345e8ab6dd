"""Layer names -> taxonomy subclasses, in English, Japanese and Chinese as Live2D artists
name PSD layers (前髪 / 后发 / "hair_front", "EyeL", 右目 ...).

Rules (documented in ``docs/stage1.md``):

- The part comes from the first rule that matches the layer's own name, then its
  group names from the nearest outwards ("白目" inside a group "右目" is an eye white).
- The side comes from the nearest name with a side token (左/右, L/R, left/right as a
  separate token or suffix). Sides are the *character's* (Live2D convention: the
  character's left appears on the viewer's right), so "左目" / "EyeL" -> ``eyes/*_l``.
  A paired part with no side in any name takes it from where it sits: right of the
  canvas centre -> the character's left.
- No rule matches: ``FALLBACK`` (``torso/accessory``), and the caller adds a note.
- Background names (背景, background, bg ...) mark a layer static.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from bunraku.rig.taxonomy import SUBCLASSES

FALLBACK = "torso/accessory"

# (CJK substrings, English words, subclass or stem). A stem without _l/_r ("eyes/iris")
# takes a side. CJK alternatives match anywhere in the name; English ones only as whole
# words of the normalised name. Ordered: specific before generic ("前髪" before "髪",
# "白目" before "目", "口内" before "口", "手首" before "首").
_RULES: list[tuple[str, str, str]] = [
    # hair
    ("前髪|前发|前髮|刘海|劉海|浏海|瀏海", r"front ?hair|hair ?front|bangs?|fringe|maegami", "hair/front"),
    ("後ろ髪|後髪|うしろ髪|后发|後發|后髮", r"back ?hair|hair ?back|rear ?hair|ushirogami", "hair/back"),
    ("横髪|よこ髪|もみあげ|揉み上げ|侧发|側發|鬓发|鬢髮", r"side ?hair|hair ?side|side ?locks?|yokogami",
     "hair/side"),
    ("ツインテ|ポニーテ|おさげ|三つ編み|編み込み|马尾|馬尾|辫子|辮子",
     r"pony ?tails?|twin ?tails?|braids?|pig ?tails?", "hair/tail"),
    # accessories whose names contain a body-part character (眼鏡, 首輪, 手首)
    ("眼鏡|メガネ|めがね|眼镜", r"glasses|spectacles", "head_accessory/ornament"),
    ("首輪|ネクタイ|ネックレス|チョーカー|领带|領帶|项链|項鍊", r"tie|necklace|collar|choker", "torso/accessory"),
    ("手首|手袋|手套", r"wrist|gloves?", "arms/hand"),
    ("足首|靴|ソックス|鞋|袜|襪", r"ankle|shoes?|socks?|boots?", "lower_body/leg"),
    # eyes (before face and hair: "目" must not fall to 顔, "まつ毛" not to 毛)
    ("白目|眼白", r"eye ?whites?|white ?of ?eye|sclera|shirome", "eyes/white"),
    ("まつ毛|まつげ|睫|まぶた|瞼|眼睑|眼瞼|眼皮|アイライン|眼线|眼線",
     r"eye ?lash(es)?|lash(es)?|eye ?lids?|lids?|eye ?line", "eyes/lash"),
    ("眉", r"brows?|eye ?brows?|mayu", "eyes/brow"),
    ("瞳|黒目|目玉|眼珠|虹膜|ハイライト|高光", r"iris|pupils?|eye ?balls?|highlights?|hitomi", "eyes/iris"),
    ("目|眼", r"eyes?|me", "eyes/lash"),
    # mouth
    ("口内|口の中|歯|舌|口腔|牙", r"teeth|tooth|tongue|mouth ?inner|inner ?mouth", "mouth/inner"),
    ("口|唇|嘴", r"mouth|lips?|kuchi", "mouth/lips"),
    # face
    ("頬|ほほ|チーク|赤面|腮红|腮紅|脸红|臉紅|鼻", r"blush|cheeks?|nose", "face/cheek"),
    ("顔|かお|輪郭|脸|臉|面部", r"face|head ?skin|kao", "face/skin"),
    # head accessories ("耳" after these: 猫耳 is an ornament)
    ("帽|フード|ヘルメット|頭巾", r"hat|cap|hood|helmet|beret", "head_accessory/hat"),
    ("リボン|髪飾り|ヘアピン|カチューシャ|角|ケモミミ|猫耳|狐耳|獣耳|天使の輪|发饰|髮飾|发夹|髮夾|蝴蝶结|蝴蝶結",
     r"ribbon|bow|hair ?pin|hair ?clip|horns?|halo|kemomimi|hair ?ornament", "head_accessory/ornament"),
    ("耳", r"ears?", "face/ear"),
    # hair, generic (after the specific hair rules and the ornaments)
    ("髪|发|髮|毛", r"hair|kami", "hair/front"),
    # torso
    ("首|脖|颈|頸", r"neck|kubi", "torso/neck"),
    ("羽|翼|鞄|バッグ|マント|襟|领|領|翅膀|包|斗篷", r"wings?|bag|scarf|cape|mantle", "torso/accessory"),
    ("服|上着|シャツ|制服|ジャケット|ドレス|衣|外套|衬衫|襯衫",
     r"shirt|jacket|clothes|clothing|dress|coat|uniform|top|garment|vest|sweater", "torso/garment"),
    ("体|胴|身|胸|躯干|軀幹", r"body|torso|chest|karada", "torso/body"),
    # arms
    ("腕|袖|臂|胳膊", r"arms?|sleeves?|ude", "arms/upper"),
    ("手|掌|指", r"hands?|fingers?|palm", "arms/hand"),
    # lower body
    ("スカート|ズボン|パンツ|短パン|裙|裤|褲", r"skirt|shorts|pants|trousers", "lower_body/skirt"),
    ("脚|足|腿", r"legs?|foot|feet|thighs?|ashi", "lower_body/leg"),
]
_COMPILED = [(re.compile(f"{cjk}|\\b(?:{en})\\b"), s) for cjk, en, s in _RULES]

_BACKGROUND = re.compile(r"背景|はいけい|\b(?:backgrounds?|bg|backdrop|paper)\b")
_LEFT = re.compile(r"左|(?:^| )(?:l|left)(?: |$)")
_RIGHT = re.compile(r"右|(?:^| )(?:r|right)(?: |$)")
_TOKEN = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+|[^\x00-\x7f]+")

assert all(s in SUBCLASSES or s + "_l" in SUBCLASSES for _, _, s in _RULES)


def normalise(name: str) -> str:
    """Lowercase words separated by single spaces: "EyeWhite_L" -> "eye white l"."""
    return " ".join(t.lower() for t in _TOKEN.findall(name))


@dataclass(frozen=True)
class NameMatch:
    """``subclass``: the taxonomy id; ``recognised``: a rule matched some name;
    ``side_from``: "name", "position" or "" (unpaired); ``background``: a background
    name was seen."""

    subclass: str
    recognised: bool
    side_from: str
    background: bool


def _part(text: str) -> str | None:
    for pattern, stem in _COMPILED:
        if pattern.search(text):
            return stem
    return None


def _side(text: str) -> str | None:
    left, right = bool(_LEFT.search(text)), bool(_RIGHT.search(text))
    if left != right:
        return "l" if left else "r"
    return None


def classify(names: list[str], centre_x: float, canvas_width: int) -> NameMatch:
    """Taxonomy subclass for a layer. ``names``: the layer's own name first, then its
    enclosing group names from the nearest outwards. ``centre_x``: the layer's content
    centre in canvas pixels (x right), used only when a paired part has no side in any
    name."""
    texts = [normalise(n) for n in names]
    background = any(_BACKGROUND.search(t) for t in texts)
    stem = next((s for s in map(_part, texts) if s is not None), None)
    if stem is None:
        return NameMatch(FALLBACK, False, "", background)
    if stem in SUBCLASSES:
        return NameMatch(stem, True, "", background)
    side = next((s for s in map(_side, texts) if s is not None), None)
    side_from = "name"
    if side is None:
        # Character's left is on the viewer's right.
        side = "l" if centre_x >= canvas_width / 2 else "r"
        side_from = "position"
    return NameMatch(f"{stem}_{side}", True, side_from, background)
