"""Holes a pose opens (bunraku.bench.holes)."""

from __future__ import annotations

import dataclasses

import numpy as np

from bunraku.bench.holes import hole_fraction, rig_holes, tear_fraction


def test_hole_and_tear_fractions_count_what_they_say():
    rest = np.zeros((20, 20))
    rest[2:18, 2:18] = 1.0  # a 16x16 character: 256 px
    key = rest.copy()
    key[8:10, 8:12] = 0.0  # a gap opens inside: 8 px, enclosed
    key[2:4, 2:18] = 0.0  # the top edge moves off: 32 px, open to the outside
    assert tear_fraction(key, rest, 256) == 8 / 256
    assert hole_fraction(key, rest, 256) == 40 / 256
    assert hole_fraction(rest, rest, 256) == 0.0 and tear_fraction(rest, rest, 256) == 0.0


def test_a_rig_against_itself_has_no_holes_and_a_displaced_one_has():
    from bunraku.example import example_bundle_path
    from bunraku.rig import load

    rig = load(example_bundle_path())
    same = rig_holes(rig, rig, params=["ParamAngleX", "ParamEyeLOpen"], size=128)
    assert [(r["param"], r["key"]) for r in same["per_key"]] == [
        ("ParamAngleX", -30.0), ("ParamAngleX", 30.0), ("ParamEyeLOpen", 0.0)]
    assert same["hole"] == 0.0
    alone = rig_holes(rig, params=["ParamAngleX"], size=128)
    # the tear needs no artist: the same either way, and small on the hand-made rig
    assert alone["hole"] is None
    assert alone["tear"] == (same["per_key"][0]["tear"] + same["per_key"][1]["tear"]) / 2 < 0.001
    # the head pushed a quarter of the frame off on a head turn: what the artist's rig
    # covers there, ours leaves bare
    tracks = [dataclasses.replace(t, offsets=t.offsets + np.float32(0.5) * (t.keys[:, None, None] != 0))
              if t.parameter == "ParamAngleX" else t for t in rig.tracks]
    off = rig_holes(dataclasses.replace(rig, tracks=tracks), rig, params=["ParamAngleX"], size=128)
    assert off["hole"] > 0.1
