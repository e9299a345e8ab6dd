"""Names of imported bundles: unique, file-system safe, from the model files' names."""

from __future__ import annotations

import re
from pathlib import Path

from bunraku.corpus.cubism3 import is_cubism3_json
from bunraku.corpus.source import SourceError, read_json


def bundle_names(models: list[Path], formats: list[str]) -> list[str]:
    """Unique bundle names: ``c2-<stem>`` / ``c3-<stem>``, with the nearest parent folder
    that tells them apart appended where two models would collide."""
    tag = {"cubism2": "c2", "cubism3": "c3"}
    base = []
    for m, f in zip(models, formats):
        stem = m.name
        for suf in (".model3.json", ".model.json", ".json"):
            if stem.lower().endswith(suf):
                stem = stem[: -len(suf)]
                break
        if stem.lower() == "index":
            stem = m.parent.name
        base.append(f"{tag.get(f, 'x')}-{stem}")
    out = list(base)
    for i, b in enumerate(base):
        if base.count(b) > 1:
            for anc in models[i].parents:
                if anc.name and anc.name.lower() not in (b.split("-", 1)[1].lower(), "assets", "package"):
                    out[i] = f"{b}-{anc.name}"
                    break
    return [re.sub(r"[^A-Za-z0-9._-]+", "_", n).strip("_") for n in out]


def model_format(path: Path) -> str:
    """``"cubism3"`` or ``"cubism2"``: what the model json is (by its content, else its name)."""
    try:
        return "cubism3" if is_cubism3_json(read_json(path)) else "cubism2"
    except SourceError:
        return "cubism3" if path.name.lower().endswith(".model3.json") else "cubism2"
