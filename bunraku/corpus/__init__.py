"""Real Live2D models (Cubism 2 and Cubism 3+) as Rigs: readers, conversion, fidelity
checks, augmentations and the npm fetcher. See ``docs/corpus-import.md``."""

from __future__ import annotations

from pathlib import Path

from bunraku.corpus.naming import bundle_names, model_format
from bunraku.corpus.source import SourceError, SourceModel, read_json


def load_source(model_json: Path | str) -> SourceModel:
    """Load a ``.model.json`` / ``index.json`` (Cubism 2) or ``.model3.json`` (Cubism 3+)."""
    from bunraku.corpus.cubism2 import Cubism2Model, is_cubism2_json
    from bunraku.corpus.cubism3 import Cubism3Model, is_cubism3_json

    path = Path(model_json)
    if not path.is_file():
        raise SourceError(f"{path}: no such model file")
    doc = read_json(path)
    if is_cubism3_json(doc):
        return Cubism3Model(path)
    if is_cubism2_json(doc):
        return Cubism2Model(path)
    raise SourceError(f"{path}: not a Live2D model json (no .moc or FileReferences.Moc entry)")


def find_models(root: Path | str) -> list[Path]:
    """Every model json under ``root`` (sorted): ``*.model3.json``, ``*.model.json`` and
    ``index.json`` / other ``*.json`` whose ``model`` entry names a ``.moc``."""
    root = Path(root)
    if root.is_file():
        return [root]
    out = []
    seen: set[tuple] = set()
    for p in sorted(root.rglob("*.json"), key=lambda q: (str(q.parent), q.name.lower() != "index.json", q.name)):
        n = p.name.lower()
        if n.endswith(".model3.json") or n.endswith(".model.json"):
            out.append(p)
        elif n == "index.json" or n == "model.json":
            try:
                doc = read_json(p)
            except SourceError:
                continue
            m = doc.get("model")
            if isinstance(m, str) and m.lower().endswith(".moc"):
                # dill's folders hold index.json and model.json naming the same files
                key = (str(p.parent), m, str(doc.get("textures")))
                if key not in seen:
                    seen.add(key)
                    out.append(p)
    return sorted(out)


__all__ = ["SourceError", "SourceModel", "bundle_names", "find_models", "load_source", "model_format"]
