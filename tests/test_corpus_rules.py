"""Taxonomy rules for imported drawables and the npm fetcher's integrity checks (no
network: the download is replaced by a local tarball)."""

from __future__ import annotations

import base64
import hashlib
import io
import tarfile

import pytest

from bunraku.corpus import fetch as fetch_mod
from bunraku.corpus.taxonomy_rules import classify, words
from bunraku.errors import UserError


def test_words_split_ids():
    assert words("PartArmLA") == "part arm la"
    assert words("D_EYE_BALL.00") == "d eye ball 00"
    assert words("PARTS_01_HAIR_TWIN_L") == "parts 01 hair twin l"


@pytest.mark.parametrize(
    "texts, right_of_part, expect, by, side_by",
    [
        ([("id", "D_EYE_BALL.00"), ("part", "PARTS_01_EYE_BALL_001")], True, "eyes/iris_l", "id", "position"),
        ([("id", "D_EYE_BALL.00"), ("part", "PARTS_01_EYE_BALL_001")], False, "eyes/iris_r", "id", "position"),
        ([("id", "ArtMesh12"), ("part", "右腕A"), ("part", "PartArmRA")], True, "arms/upper_r", "part", "name"),
        ([("id", "ArtMesh3"), ("part", "前髪"), ("part", "PartHairFront")], None, "hair/front", "part", ""),
        ([("id", "ArtMesh3"), ("part", "後ろ髪"), ("part", "PartHairBack")], None, "hair/back", "part", ""),
        ([("id", "x"), ("part", "左手")], None, "arms/hand_l", "part", "name"),
        ([("id", "x"), ("part", "刘海")], None, "hair/front", "part", ""),
        ([("id", "x"), ("part", "眼白"), ("ancestor", "右眼")], None, "eyes/white_r", "part", "name"),
        ([("id", "D_MOUTH.00")], None, "mouth/lips", "id", ""),
        ([("id", "D_HOHO.01")], None, "face/cheek", "id", ""),
        ([("id", "D_HAIR_TWIN.03"), ("part", "PARTS_01_HAIR_TWIN_L")], None, "hair/tail", "id", ""),
        ([("id", "ArtMesh1"), ("part", "ネコミミ"), ("part", "PartCatEar")], None, "head_accessory/ornament", "part", ""),
        ([("id", "ArtMesh9"), ("part", "Smoke")], None, "torso/accessory", "fallback", ""),
    ],
)
def test_classify(texts, right_of_part, expect, by, side_by):
    d = classify(texts, right_of_part)
    assert (d.subclass, d.by, d.side_by) == (expect, by, side_by)


def test_eye_colour_guess():
    import numpy as np

    white = np.full((8, 8, 4), 250, np.uint8)
    dark = np.zeros((8, 8, 4), np.uint8)
    dark[..., 3] = 255
    assert classify([("id", "D_EYE.00")], True, white).subclass == "eyes/white_l"
    d = classify([("id", "D_EYE.00")], True, dark)
    assert d.subclass == "eyes/lash_l" and d.colour_guess


def _tgz() -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        data = b'{"model": "m.moc"}'
        info = tarfile.TarInfo("package/assets/x.model.json")
        info.size = len(data)
        tf.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def test_fetch_verifies_and_caches(tmp_path, monkeypatch):
    blob = _tgz()
    good = "sha512-" + base64.b64encode(hashlib.sha512(blob).digest()).decode()
    calls = []

    class _Resp(io.BytesIO):
        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

    def fake_urlopen(url, timeout=None):
        calls.append(url)
        return _Resp(blob)

    monkeypatch.setattr(fetch_mod.urllib.request, "urlopen", fake_urlopen)
    pkg = fetch_mod.Package("live2d-widget-model-test", "1.0.0", good)
    folder = fetch_mod.fetch(pkg, tmp_path)
    assert (folder / "package/assets/x.model.json").is_file()
    assert calls == [f"{fetch_mod.registry()}/live2d-widget-model-test/-/live2d-widget-model-test-1.0.0.tgz"]
    fetch_mod.fetch(pkg, tmp_path)
    assert len(calls) == 1  # cached

    bad = fetch_mod.Package("live2d-widget-model-bad", "1.0.0", "sha512-" + base64.b64encode(b"0" * 64).decode())
    with pytest.raises(UserError, match="integrity check failed"):
        fetch_mod.fetch(bad, tmp_path)
    assert not list(tmp_path.glob("live2d-widget-model-bad*"))


def test_fetch_selection():
    names = [p.name for p in fetch_mod.select(None)]
    assert len(names) == 17 and "dill-live2dapi" not in names
    assert len(fetch_mod.select(None, include_large=True)) == 18
    assert [p.name for p in fetch_mod.select(["wanko"])] == ["live2d-widget-model-wanko"]
    with pytest.raises(UserError, match="unknown package"):
        fetch_mod.select(["nope"])
