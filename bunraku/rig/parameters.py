"""Standard Live2D parameter ids, ranges and the paper's 8- and 24-parameter vocabularies.

Source: ``docs/parameters.md`` (Live2D's Standard Parameter List). Ranges are
defaults; a real model's own declared range overrides them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StandardParameter:
    id: str
    min: float
    default: float
    max: float
    cubism2: str


def _p(pid: str, lo: float, d: float, hi: float, c2: str) -> StandardParameter:
    return StandardParameter(pid, lo, d, hi, c2)


STANDARD: dict[str, StandardParameter] = {
    p.id: p
    for p in (
        _p("ParamAngleX", -30, 0, 30, "PARAM_ANGLE_X"),
        _p("ParamAngleY", -30, 0, 30, "PARAM_ANGLE_Y"),
        _p("ParamAngleZ", -30, 0, 30, "PARAM_ANGLE_Z"),
        _p("ParamEyeLOpen", 0, 1, 1, "PARAM_EYE_L_OPEN"),
        _p("ParamEyeROpen", 0, 1, 1, "PARAM_EYE_R_OPEN"),
        _p("ParamEyeLSmile", 0, 0, 1, "PARAM_EYE_L_SMILE"),
        _p("ParamEyeRSmile", 0, 0, 1, "PARAM_EYE_R_SMILE"),
        _p("ParamEyeBallX", -1, 0, 1, "PARAM_EYE_BALL_X"),
        _p("ParamEyeBallY", -1, 0, 1, "PARAM_EYE_BALL_Y"),
        _p("ParamBrowLY", -1, 0, 1, "PARAM_BROW_L_Y"),
        _p("ParamBrowRY", -1, 0, 1, "PARAM_BROW_R_Y"),
        _p("ParamBrowLX", -1, 0, 1, "PARAM_BROW_L_X"),
        _p("ParamBrowRX", -1, 0, 1, "PARAM_BROW_R_X"),
        _p("ParamBrowLAngle", -1, 0, 1, "PARAM_BROW_L_ANGLE"),
        _p("ParamBrowRAngle", -1, 0, 1, "PARAM_BROW_R_ANGLE"),
        _p("ParamBrowLForm", -1, 0, 1, "PARAM_BROW_L_FORM"),
        _p("ParamBrowRForm", -1, 0, 1, "PARAM_BROW_R_FORM"),
        _p("ParamMouthForm", -1, 0, 1, "PARAM_MOUTH_FORM"),
        _p("ParamMouthOpenY", 0, 0, 1, "PARAM_MOUTH_OPEN_Y"),
        _p("ParamCheek", 0, 0, 1, "PARAM_TERE"),
        _p("ParamBodyAngleX", -10, 0, 10, "PARAM_BODY_ANGLE_X"),
        _p("ParamBodyAngleY", -10, 0, 10, "PARAM_BODY_ANGLE_Y"),
        _p("ParamBodyAngleZ", -10, 0, 10, "PARAM_BODY_ANGLE_Z"),
        _p("ParamBreath", 0, 0, 1, "PARAM_BREATH"),
        _p("ParamHairFront", -1, 0, 1, "PARAM_HAIR_FRONT"),
        _p("ParamHairSide", -1, 0, 1, "PARAM_HAIR_SIDE"),
        _p("ParamHairBack", -1, 0, 1, "PARAM_HAIR_BACK"),
        _p("ParamHairFluffy", -1, 0, 1, "PARAM_HAIR_FUWA"),
        _p("ParamShoulderY", -10, 0, 10, "PARAM_SHOULDER_X"),
        _p("ParamBustX", -1, 0, 1, "PARAM_BUST_X"),
        _p("ParamBustY", -1, 0, 1, "PARAM_BUST_Y"),
        _p("ParamBaseX", -10, 0, 10, "PARAM_BASE_X"),
        _p("ParamBaseY", -10, 0, 10, "PARAM_BASE_Y"),
    )
}

#: The paper's headline vocabulary. List order is the embedding index of a Stage 2 model.
VOCAB_8: tuple[str, ...] = (
    "ParamAngleX",
    "ParamAngleY",
    "ParamAngleZ",
    "ParamBodyAngleX",
    "ParamBodyAngleZ",
    "ParamEyeLOpen",
    "ParamEyeROpen",
    "ParamMouthOpenY",
)

#: The paper's 24-parameter vocabulary: the 8 first (so their embedding rows warm-start).
VOCAB_24: tuple[str, ...] = VOCAB_8 + (
    "ParamEyeBallX",
    "ParamEyeBallY",
    "ParamEyeLSmile",
    "ParamEyeRSmile",
    "ParamMouthForm",
    "ParamBrowLY",
    "ParamBrowRY",
    "ParamBrowLForm",
    "ParamBrowRForm",
    "ParamBrowLAngle",
    "ParamBrowRAngle",
    "ParamHairFront",
    "ParamHairSide",
    "ParamHairBack",
    "ParamBreath",
    "ParamBodyAngleY",
)

assert len(VOCAB_24) == 24 and len(set(VOCAB_24)) == 24

#: Cubism 2 id -> Cubism 3 id.
CUBISM2_ALIASES: dict[str, str] = {p.cubism2: p.id for p in STANDARD.values()}


def canonical_id(pid: str) -> str:
    """Map a Cubism 2 id (``PARAM_ANGLE_X``) to its Cubism 3 id; other ids pass through."""
    return CUBISM2_ALIASES.get(pid, pid)


#: Under a left-right mirror of the character these parameters swap with each other ...
MIRROR_SWAPS: dict[str, str] = {}
for _a, _b in (
    ("ParamEyeLOpen", "ParamEyeROpen"),
    ("ParamEyeLSmile", "ParamEyeRSmile"),
    ("ParamBrowLY", "ParamBrowRY"),
    ("ParamBrowLX", "ParamBrowRX"),
    ("ParamBrowLAngle", "ParamBrowRAngle"),
    ("ParamBrowLForm", "ParamBrowRForm"),
):
    MIRROR_SWAPS[_a] = _b
    MIRROR_SWAPS[_b] = _a

#: ... and these change sign (they measure a horizontal direction or an in-plane rotation).
MIRROR_NEGATES: frozenset[str] = frozenset(
    {
        "ParamAngleX",
        "ParamAngleZ",
        "ParamBodyAngleX",
        "ParamBodyAngleZ",
        "ParamEyeBallX",
        "ParamBrowLX",
        "ParamBrowRX",
        "ParamHairFront",
        "ParamHairSide",
        "ParamHairBack",
        "ParamBustX",
        "ParamBaseX",
    }
)
