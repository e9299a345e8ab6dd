"""Argument helpers shared by subcommands: parsing ``--set P=V`` and loading bundles."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from bunraku.errors import UserError
from bunraku.rig import Rig, load


def parse_set(items: list[str] | None) -> dict[str, float]:
    """``["ParamAngleX=30", ...]`` -> {"ParamAngleX": 30.0}. Every value is a finite
    number (``nan``, ``inf`` and ``1e309`` are input errors, not values to clamp)."""
    out: dict[str, float] = {}
    for item in items or []:
        pid, sep, val = item.partition("=")
        if not sep or not pid.strip():
            raise UserError(f"--set {item!r}: expected PARAM=VALUE, e.g. ParamAngleX=30")
        try:
            v = float(val)
        except ValueError:
            raise UserError(f"--set {item!r}: {val!r} is not a number") from None
        if not math.isfinite(v):
            raise UserError(f"--set {item!r}: {val!r} is not a finite number")
        out[pid.strip()] = v
    return out


def add_set_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set", action="append", metavar="PARAM=VALUE", default=[],
        help="set a parameter (repeatable), e.g. --set ParamAngleX=30",
    )


def load_bundle(path: str | Path) -> Rig:
    return load(path)
