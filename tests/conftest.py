"""Shared fixtures. Slow tests run only with BUNRAKU_SLOW=1 (see README, "Tests")."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
SAMPLES = SHARED / "data" / "live2d-samples" / "cubism3"


def pytest_collection_modifyitems(config, items):
    if os.environ.get("BUNRAKU_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow test: set BUNRAKU_SLOW=1 to run it")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"{SHARED} is absent: the real-model tests need ../shared beside the repo")
    return SHARED


@pytest.fixture(scope="session")
def samples_dir() -> Path:
    if not SAMPLES.is_dir():
        pytest.skip(f"{SAMPLES} is absent: Cubism 3+ sample models are needed for this test")
    return SAMPLES


@pytest.fixture
def bundle_variant(tmp_path):
    """``make(src, name, edit)``: a copy of bundle ``src`` at ``tmp_path / name`` whose
    rig.json went through ``edit(doc)`` (a function changing the parsed document in place);
    returns the copy's path. For the reader's version and schema cases."""
    import json
    import shutil

    def make(src: Path, name: str, edit) -> Path:
        dst = tmp_path / name
        shutil.copytree(src, dst)
        doc = json.loads((dst / "rig.json").read_text())
        edit(doc)
        (dst / "rig.json").write_text(json.dumps(doc))
        return dst

    return make
