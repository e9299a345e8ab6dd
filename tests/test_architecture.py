"""The import graph of the package (``docs/architecture.md``): every import, function-local
ones included, follows the allowed map below, and the units form no cycle."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "bunraku"

# Units are the subpackages and the top-level modules. ``BASE`` may be imported by all.
BASE = {"errors", "fsio", "geometry", "images", "__init__"}
# unit -> the units (besides BASE and itself) it may import; lower layers first.
ALLOWED: dict[str, set[str]] = {
    "errors": set(), "fsio": {"errors"}, "geometry": set(), "images": {"errors"}, "__init__": set(),
    "threads": set(),
    "rig": set(),
    "mesh": {"rig"},
    "cubism": set(),
    "render": {"rig"},
    "decompose": {"rig", "mesh", "render"},
    "animate": {"rig", "mesh"},
    "export": {"rig", "mesh", "render", "cubism"},
    "edit": {"rig", "render"},
    "viewer": {"rig"},
    "corpus": {"rig", "mesh", "render", "cubism"},
    "bench": {"rig", "mesh", "render", "decompose", "animate"},
    "example": {"rig", "export"},
    "recognize": {"rig", "mesh", "render", "cubism", "decompose", "animate", "corpus"},
    "train": {"rig", "mesh", "render", "cubism", "decompose", "animate", "export", "corpus", "bench", "recognize"},
    "pipeline": {"rig", "mesh", "render", "cubism", "decompose", "animate", "export", "corpus", "recognize"},
    "cli": {"rig", "mesh", "render", "cubism", "decompose", "animate", "export", "edit", "viewer",
            "corpus", "bench", "train", "pipeline", "recognize", "livebench", "threads"},
    "demo": {"rig", "render", "example", "pipeline"},
    "livebench": {"rig", "mesh", "render", "decompose", "animate", "corpus", "bench", "train", "pipeline", "recognize",
                  "threads"},
    "testing": {"rig"},
    "__main__": {"cli"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(path: Path) -> list[tuple[str, int]]:
    """(imported bunraku module, line) for every import in the file, at any depth."""
    mod = _module_name(path)
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((target, node.lineno))
    return [(t, ln) for t, ln in out if t == "bunraku" or t.startswith("bunraku.")]


def _edges() -> dict[tuple[str, str], list[str]]:
    edges: dict[tuple[str, str], list[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        src = _unit(_module_name(path))
        for target, line in _imports(path):
            dst = _unit(target)
            if dst != src:
                edges.setdefault((src, dst), []).append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}")
    return edges


def test_every_unit_is_in_the_map():
    units = {_unit(_module_name(p)) for p in PACKAGE.rglob("*.py")}
    assert units <= set(ALLOWED), f"units missing from the allowed map: {sorted(units - set(ALLOWED))}"


def test_imports_follow_the_allowed_map():
    bad = [where for (src, dst), wheres in _edges().items()
           if dst not in BASE and dst not in ALLOWED[src] for where in wheres]
    bad += [where for (src, dst), wheres in _edges().items()
            if src in BASE and dst not in ALLOWED[src] for where in wheres]
    assert not bad, "imports outside the allowed map (docs/architecture.md):\n" + "\n".join(bad)


def test_the_allowed_map_has_no_cycle():
    graph = {u: set(v) | (BASE - {u} if u not in BASE else set()) for u, v in ALLOWED.items()}
    for u in BASE:
        graph[u] = set(ALLOWED[u])
    state: dict[str, int] = {}

    def visit(u: str, stack: list[str]) -> None:
        state[u] = 1
        for v in sorted(graph[u]):
            assert state.get(v) != 1, f"cycle: {' -> '.join(stack + [u, v])}"
            if v not in state:
                visit(v, stack + [u])
        state[u] = 2

    for u in sorted(graph):
        if u not in state:
            visit(u, [])


def test_runtime_never_imports_training_code():
    """Stage 1 and Stage 2 inference (decompose, animate) and the pipeline sit below the
    trainers: no import path from them reaches ``bunraku.train``."""
    reach: dict[str, set[str]] = {}

    def closure(u: str) -> set[str]:
        if u not in reach:
            reach[u] = set()
            for v in ALLOWED[u] | (BASE - {u}):
                reach[u] |= {v} | closure(v)
        return reach[u]

    for unit in ("decompose", "animate", "pipeline", "export", "render", "mesh", "rig"):
        assert "train" not in closure(unit), unit


def test_help_imports_no_heavy_library():
    """``bunraku --help`` builds every parser without SciPy, OpenCV, torch or moderngl."""
    import subprocess
    import sys

    code = ("import sys, bunraku.cli as c; c.build_parser(); "
            "print(','.join(m for m in ('scipy', 'cv2', 'torch', 'moderngl') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=PACKAGE.parent).stdout.strip()
    assert out == "", f"bunraku --help imports {out}"
