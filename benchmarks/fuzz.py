"""Bunraku's fuzzer: seeded mutators for every reader, run through the real CLI.

    python benchmarks/fuzz.py --seed 1 --count 500 --out /tmp/fuzz [--readers bundle,psd] [--jobs 2]

Every case is a plan (pure data: which base input to copy, which mutation ops to apply,
which CLI argv to run) drawn from ``random.Random(f"{seed}:{reader}:{index}")``, so a
seed always gives the same inputs. Worker subprocesses build each case in its own folder
and call ``bunraku.cli.main(argv)`` in-process, many cases each, under a per-input time
limit and an address-space limit; a worker that dies or hangs is replaced and the batch
goes on after the offending case. Each case is classified (see ``docs/fuzzing.md``):

- ``clean``: exit 0 with valid output, exit 2 with one ``bunraku: error:`` stderr line
  (or argparse's usage message), or ``import``'s exit 1 with one ``skipped`` line a model;
- ``crash``: a traceback, an exception escaping ``main``, a native crash, another exit code;
- ``hang``: the time limit;
- ``memory``: a ``MemoryError``, the address-space limit, or a peak RSS over the limit
  for an input of at most 1 MB;
- ``wrong``: a wrong success: exit 0 on an input the plan marks invalid, NaN/Infinity
  in JSON output, an output holding a file from outside the input, a failed command that
  left its output behind, or exit 2 with more than the one error line.

Findings are deduplicated by (command, class, exception type, last frame inside
``bunraku/``); the first case of each is kept under ``OUT/repro/`` with ``repro.sh``.
``OUT/report.json`` holds the table (reader x mutation class x class) and the findings.
"""

from __future__ import annotations

import argparse
import base64
import functools
import io
import json
import math
import os
import random
import re
import selectors
import shutil
import signal
import struct
import subprocess
import sys
import time
import traceback
import zlib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "bunraku" / "example" / "data"
SAMPLES = Path(os.environ.get("BUNRAKU_SAMPLES", REPO.parent / "shared" / "data" / "live2d-samples" / "cubism3"))
#: the corpus cache of ``bunraku corpus fetch`` (tests/test_corpus_import.py uses it too)
CUBISM2_CACHE = Path(os.environ.get("BUNRAKU_CORPUS_CACHE", "~/.cache/bunraku/corpus")).expanduser()
CUBISM2_PACKAGE = "live2d-widget-model-wanko-1.0.5"

#: the tool's one pixel limit (bunraku.images.MAX_PIXELS); kept here so that generating
#: cases never imports the code under test
MAX_PIXELS = 4096 * 4096
#: a text no input of ours contains: an output holding it copied a file from outside
CANARY = b"BUNRAKU-FUZZ-CANARY-6f1d2c"
CLASSES = ("clean", "crash", "hang", "memory", "wrong")
BAD = ("crash", "hang", "memory", "wrong")
#: the time limit of a command's first input in a worker is this many times the limit
COLD = 3
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "PYTHONHASHSEED": "0", "TQDM_DISABLE": "1", "PYTHONDONTWRITEBYTECODE": "1"}


# --------------------------------------------------------------------------- values

NUMBERS = [0, -1, 1, 2, 3, 2**31, 2**32, 2**62, 2**63, 2**64, -(2**63), 10**30, 10**5, 1e308, -1e308,
           3e38, 1e-45, 0.5, -0.0, float("nan"), float("inf"), float("-inf")]
NUMBER_ARGS = ["nan", "NaN", "inf", "-inf", "1e309", "0", "-0", "-1", "-5", "1", "2", "0.5", "1e308",
               "100000", "100000000", "2147483648", "99999999999999999999", "1e-300", "abc", "", "0x10"]

#: the values just outside each flag rule of ARG_TARGETS
EDGE_ARGS = {"finite": ["nan", "inf", "-inf", "1e309", "NaN"], "positive": ["0", "-1", "-0", "nan", "inf"],
             "nonnegative": ["-1", "-5", "nan", "-inf"]}


def non_finite(v) -> bool:
    return isinstance(v, float) and not math.isfinite(v)


def arg_number(s: str) -> float | None:
    """What argparse's float() makes of ``s`` (None if it refuses it)."""
    try:
        return float(s)
    except ValueError:
        return None


def json_paths(doc, prefix=()) -> list[tuple]:
    """Every path (tuple of keys and indices) in a JSON document, parents first."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += json_paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += json_paths(v, prefix + (i,))
    return out


def json_get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def nested(depth: int, kind: str) -> str:
    """Raw JSON text nested ``depth`` deep (json.dumps itself would recurse)."""
    return "[" * depth + "]" * depth if kind == "list" else '{"a":' * depth + "1" + "}" * depth


def swap_type(rng: random.Random, value):
    """A value of another JSON type than ``value`` (an int may become the same float)."""
    if isinstance(value, bool):
        pool = [1, "true", None, [value]]
    elif isinstance(value, int):
        pool = [float(value), str(value), None, [value], {}, True]
    elif isinstance(value, float):
        pool = [str(value), None, [value], False]  # not int(value): a JSON number may be written either way
    elif isinstance(value, str):
        pool = [123, None, [value], {}, True, 1.5]
    elif isinstance(value, list):
        pool = [{}, "x", 5, None, [5], [[]], [None] * 3]
    elif isinstance(value, dict):
        pool = [[], 5, "x", None, [value]]
    else:
        pool = [0, "x", [], {}]
    return rng.choice(pool)


# --------------------------------------------------------------------------- plans

class Plan:
    """One case: base copies and mutation ops (JSON-able), the argv, and why exit 0
    would be wrong (``must_fail``, None when the input may be valid)."""

    def __init__(self, reader: str, mclass: str, command: str, argv: list[str]):
        self.reader, self.mclass, self.command, self.argv = reader, mclass, command, argv
        self.ops: list[list] = []
        self.must_fail: str | None = None
        self.outputs: list[str] = [a for a in argv if a.startswith("out/")]

    def op(self, *args) -> Plan:
        self.ops.append(list(args))
        return self

    def fail(self, why: str) -> Plan:
        self.must_fail = self.must_fail or why
        return self

    def to_dict(self, case_id: int) -> dict:
        return {"id": case_id, "reader": self.reader, "mclass": self.mclass, "command": self.command,
                "argv": self.argv, "ops": self.ops, "must_fail": self.must_fail, "outputs": self.outputs}


_JSON_CACHE: dict[str, object] = {}


def base_json(key: str, rel: str):
    """A base input's JSON document (read once per process)."""
    k = f"{key}/{rel}"
    if k not in _JSON_CACHE:
        _JSON_CACHE[k] = json.loads((base_path(key) / rel).read_text(encoding="utf-8"))
    return _JSON_CACHE[k]


def base_path(key: str) -> Path:
    """Where a base input lives (resolved on the machine that builds the case)."""
    if key == "bundle":
        return EXAMPLE / "example.bunraku"
    if key in ("psd", "png"):
        return EXAMPLE / f"example.{key}"
    if key == "layer":
        return EXAMPLE / "example.bunraku" / "textures" / "0000.png"
    if key.startswith("c3:"):
        return SAMPLES / key[3:]
    if key.startswith("c2:"):
        return CUBISM2_CACHE / CUBISM2_PACKAGE
    raise KeyError(key)


# ---- bundles

BUNDLE_COMMANDS = {
    "info": ["info", "in.bunraku"],
    "info-json": ["info", "--json", "in.bunraku"],
    "pose": ["pose", "--json", "in.bunraku"],
    "render": ["render", "in.bunraku", "-o", "out/r.png", "--size", "96"],
    "render-full": ["render", "in.bunraku", "-o", "out/r.png"],
    "loop": ["loop", "in.bunraku", "--param", "ParamAngleX", "-o", "out/l.gif", "--frames", "2", "--size", "48"],
    "edit": ["edit", "in.bunraku", "-o", "out/e.bunraku", "--layer", "face", "--hue", "30"],
    "export-cubism": ["export", "--to", "cubism", "in.bunraku", "-o", "out/x"],
    "export-inochi2d": ["export", "--to", "inochi2d", "in.bunraku", "-o", "out/x"],
    "export-psd": ["export", "--to", "psd", "in.bunraku", "-o", "out/x"],
    "animate": ["animate", "--keep-mesh", "in.bunraku", "-o", "out/a.bunraku"],
    "rig": ["rig", "in.bunraku", "-o", "out/r.bunraku"],
}
INTERESTING = {"width", "height", "byte_length", "vertex_count", "triangle_count", "byte_offset", "shape",
               "box", "min", "max", "default", "keys", "opacity", "version", "draw_order"}


def optional_field(path: tuple) -> bool:
    """Whether rig.json's JSON Schema lets this field be left out."""
    return (path[-1] in ("generator", "part", "draw_order") or (path[-1] == "opacity" and len(path) == 3)
            or (path[0] == "parameters" and path[-1] == "name"))


def _bundle_plan(rng: random.Random, mclass: str) -> Plan:
    cmd = rng.choice(sorted(BUNDLE_COMMANDS))
    p = Plan("bundle", mclass, cmd, list(BUNDLE_COMMANDS[cmd])).op("copy", "bundle", "in.bunraku")
    doc = base_json("bundle", "rig.json")
    paths = json_paths(doc)[1:]
    layer = rng.randrange(len(doc["layers"]))
    lay = ("layers", layer)
    tex = doc["layers"][layer]["texture"]
    if mclass == "delete":
        path = rng.choice([q for q in paths if isinstance(q[-1], str)])
        p.op("json_del", "in.bunraku/rig.json", path)
        if path[0] != "meta" and not optional_field(path):
            p.fail(f"required field {'.'.join(map(str, path))} deleted")
    elif mclass == "type":
        path = rng.choice(paths)
        new = swap_type(rng, json_get(doc, path))
        p.op("json_set", "in.bunraku/rig.json", path, new)
        if path[0] != "meta" and not isinstance(new, float) and not (path[-1] == "name" and isinstance(new, str)):
            p.fail(f"{'.'.join(map(str, path))} of the wrong type")
    elif mclass == "number":
        nums = [q for q in paths if isinstance(json_get(doc, q), (int, float)) and not isinstance(json_get(doc, q), bool)]
        good = [q for q in nums if any(isinstance(k, str) and k in INTERESTING for k in q)]
        path = rng.choice(good if rng.random() < 0.8 else nums)
        old = json_get(doc, path)
        new = rng.choice(NUMBERS + [old + 1, old - 1, old * 2, float(old)])
        p.op("json_set", "in.bunraku/rig.json", path, new)
        if non_finite(new) and path[0] != "meta":
            p.fail("a non-finite number in rig.json")
    elif mclass == "canvas":
        side = rng.choice(["width", "height"])
        new = rng.choice([10**5, 2**31, 10**30, 0, -1, 480.0, 1, 65536])
        p.op("json_set", "in.bunraku/rig.json", ["canvas", side], new)
        if not isinstance(new, float) and (new >= 10**5 or new <= 0):
            p.fail(f"canvas {side} {new}")
    elif mclass == "nesting":
        depth = rng.choice([500, 5000, 100000])
        where = rng.choice([("meta",), ("meta", "source"), lay + ("mesh",), ("parameters",), ()])
        kind = rng.choice(["list", "dict"])
        if where == ():
            p.op("write", "in.bunraku/rig.json", base64.b64encode(nested(depth, kind).encode()).decode())
            p.fail("rig.json is not a rig")
        else:
            p.op("json_raw", "in.bunraku/rig.json", list(where), nested(depth, kind))
            if where[0] != "meta":
                p.fail("a nested list where a rig field belongs")
    elif mclass == "string":
        what = rng.choice(["texture", "id", "name", "class", "uri", "param-id", "meta"])
        s = rng.choice(["x" * 5000, "a\x00b", "textures/0000.png\x00.txt", "", "\u202egnp.0000",
                        "😀" * 300, "x" * 200_000])
        path = {"texture": lay + ("texture",), "id": lay + ("id",), "name": lay + ("name",), "class": lay + ("class",),
                "uri": ("buffer", "uri"), "param-id": ("parameters", 0, "id"), "meta": ("meta", "source")}[what]
        p.op("json_set", "in.bunraku/rig.json", list(path), s)
        if what in ("texture", "uri", "class"):
            p.fail(f"a {what} of {len(s)} characters that names nothing")
    elif mclass == "path":
        field_ = rng.choice(["texture", "uri"])
        target = "textures/0000.png" if field_ == "texture" else "rig.bin"
        outside = f"../outside/{Path(target).name}"
        p.op("copy_inner", "in.bunraku/" + (tex if field_ == "texture" else "rig.bin"), "outside/" + Path(target).name)
        s = rng.choice([outside, "../" * 12 + "etc/passwd", "/etc/passwd", str(base_path("bundle") / (tex if field_ == "texture" else "rig.bin")),
                        target.replace("/", "\\"), "textures/", "textures/missing.png", "file:///etc/passwd",
                        "./" + target, "textures/../" + target])
        path = lay + ("texture",) if field_ == "texture" else ("buffer", "uri")
        p.op("json_set", "in.bunraku/rig.json", list(path), s)
        if not s.startswith("./") and "/../" not in s and s != target:
            p.fail(f"{field_} {s!r} is outside the bundle or names no file")
    elif mclass == "symlink":
        kind = rng.choice(["texture-out", "texture-self", "readme-out", "rigbin-out", "textures-dir-out",
                           "rigbin-devzero", "texture-devzero", "texture-in"])
        if kind == "texture-out":
            p.op("copy_inner", f"in.bunraku/{tex}", "outside/t.png").op("symlink", f"in.bunraku/{tex}", "../../outside/t.png")
            p.fail("a texture symlinked out of the bundle")
        elif kind == "texture-self":
            p.op("symlink", f"in.bunraku/{tex}", Path(tex).name).fail("a texture symlinked to itself")
        elif kind == "texture-in":  # a link that stays inside: valid
            p.op("copy_inner", f"in.bunraku/{tex}", "in.bunraku/textures/real.png").op("symlink", f"in.bunraku/{tex}", "real.png")
        elif kind == "readme-out":
            p.op("canary", "outside/secret.txt").op("symlink", "in.bunraku/textures/README", "../../outside/secret.txt")
        elif kind == "rigbin-out":
            p.op("copy_inner", "in.bunraku/rig.bin", "outside/rig.bin").op("symlink", "in.bunraku/rig.bin", "../outside/rig.bin")
            p.fail("rig.bin symlinked out of the bundle")
        elif kind == "textures-dir-out":
            p.op("move", "in.bunraku/textures", "outside/textures").op("symlink", "in.bunraku/textures", "../outside/textures")
            p.fail("the textures folder symlinked out of the bundle")
        elif kind == "rigbin-devzero":
            p.op("symlink", "in.bunraku/rig.bin", "/dev/zero").fail("rig.bin is /dev/zero")
        else:
            p.op("symlink", f"in.bunraku/{tex}", "/dev/zero").fail("a texture is /dev/zero")
    elif mclass == "accessor":
        acc = rng.choice(["vertices", "triangles", "uvs"])
        apath = lay + ("mesh", acc)
        a = json_get(doc, apath)
        kind = rng.choice(["dtype", "misalign", "shape", "beyond", "dtype-name"])
        if kind == "dtype":
            p.op("json_set", "in.bunraku/rig.json", list(apath) + ["dtype"], "uint32" if a["dtype"] == "float32" else "float32")
            p.fail(f"{acc} of the wrong dtype")
        elif kind == "dtype-name":
            p.op("json_set", "in.bunraku/rig.json", list(apath) + ["dtype"], rng.choice(["float64", "int8", "<f4", "", "object"]))
            p.fail(f"{acc} of an unknown dtype")
        elif kind == "misalign":
            p.op("json_set", "in.bunraku/rig.json", list(apath) + ["byte_offset"], a["byte_offset"] + rng.choice([1, 4]))
            p.fail(f"{acc} not 8-byte aligned")
        elif kind == "shape":
            shp = list(a["shape"])
            i = rng.randrange(len(shp))
            shp[i] = rng.choice([shp[i] + 1, shp[i] - 1, 0, 2**62])
            p.op("json_set", "in.bunraku/rig.json", list(apath) + ["shape"], shp)
            p.fail(f"{acc} shape disagrees with the counts")
        else:
            p.op("json_set", "in.bunraku/rig.json", list(apath) + ["byte_offset"], doc["buffer"]["byte_length"] - 8)
            p.fail(f"{acc} runs past the buffer")
        if rng.random() < 0.3:  # the uvs accessor aliasing the vertices: valid bytes, odd rig
            p.op("json_set", "in.bunraku/rig.json", list(lay + ("mesh", "uvs")), json_get(doc, lay + ("mesh", "vertices")))
    elif mclass == "rigbin":
        n = doc["buffer"]["byte_length"]
        kind = rng.choice(["truncate", "extend", "sparse", "flip", "nan"])
        if kind == "truncate":
            p.op("truncate", "in.bunraku/rig.bin", rng.randrange(n)).fail("rig.bin shorter than byte_length")
        elif kind == "extend":
            p.op("truncate", "in.bunraku/rig.bin", n + rng.choice([1, 8, 4096])).fail("rig.bin longer than byte_length")
        elif kind == "sparse":
            size = rng.choice([8 << 30, 3 << 30, 1 << 40])
            p.op("truncate", "in.bunraku/rig.bin", size).op("json_set", "in.bunraku/rig.json", ["buffer", "byte_length"], size)
        elif kind == "flip":
            for _ in range(rng.randint(1, 8)):
                p.op("patch", "in.bunraku/rig.bin", rng.randrange(n), rng.randbytes(rng.randint(1, 4)).hex())
        else:  # a NaN (or a huge index) into the first layer's vertices
            off = doc["layers"][0]["mesh"][rng.choice(["vertices", "triangles"])]["byte_offset"]
            p.op("patch", "in.bunraku/rig.bin", off, rng.choice(["0000c07f", "0000807f", "ffffff7f"]))
            p.fail("a non-finite vertex or an index out of range")
    elif mclass == "texture":
        kind = rng.choice(["truncate", "garbage", "bomb", "resize", "jpeg", "16bit", "ztxt", "empty"])
        f = f"in.bunraku/{tex}"
        if kind == "truncate":
            frac = rng.random()
            p.op("truncate_frac", f, frac)
            if frac < 0.9:  # a cut past the last chunk's trailer may leave every pixel intact
                p.fail("a truncated texture")
        elif kind == "garbage":
            p.op("write", f, base64.b64encode(rng.randbytes(300)).decode()).fail("a texture that is no image")
        elif kind == "empty":
            p.op("write", f, "").fail("an empty texture")
        elif kind == "bomb":
            p.op("png_size", f, rng.choice([60000, 100000, 2**31 - 1]), rng.choice([60000, 12000])).fail("a texture over the pixel limit")
        elif kind == "resize":
            p.op("reencode", f, {"resize": [rng.choice([1, -1, 10]), 0]}).fail("a texture whose size disagrees with its box")
        elif kind == "jpeg":
            p.op("reencode", f, {"format": "JPEG", "mode": "RGB"})
        elif kind == "16bit":
            p.op("reencode", f, {"mode": "I;16"})
        else:
            p.op("png_chunk", f, "zTXt", rng.choice([64 << 20, 8 << 20]))
    return p


# ---- CLI arguments

ARG_TARGETS = [  # (command, flag, argv before the value, argv after, what makes a value invalid)
    ("render", "--set", ["render", "in.bunraku", "-o", "out/r.png", "--size", "64", "--set"], "ParamAngleX=", "finite"),
    ("pose", "--set", ["pose", "--json", "in.bunraku", "--set"], "ParamAngleX=", "finite"),
    ("render", "--size", ["render", "in.bunraku", "-o", "out/r.png", "--size"], "", "positive"),
    ("loop", "--fps", ["loop", "in.bunraku", "--param", "ParamAngleX", "-o", "out/l.gif", "--frames", "2", "--size", "32", "--fps"], "", "positive"),
    ("loop", "--frames", ["loop", "in.bunraku", "--param", "ParamAngleX", "-o", "out/l.gif", "--size", "32", "--frames"], "", "positive"),
    ("loop", "--size", ["loop", "in.bunraku", "--param", "ParamAngleX", "-o", "out/l.gif", "--frames", "2", "--size"], "", "positive"),
    ("mesh", "--budget", ["mesh", "layer.png", "--json", "--budget"], "", "nonnegative"),
    ("mesh", "--seed", ["mesh", "layer.png", "--json", "--seed"], "", "any"),
    ("edit", "--hue", ["edit", "in.bunraku", "-o", "out/e.bunraku", "--layer", "face", "--hue"], "", "finite"),
    ("edit", "--saturation", ["edit", "in.bunraku", "-o", "out/e.bunraku", "--layer", "face", "--saturation"], "", "finite"),
    ("edit", "--value", ["edit", "in.bunraku", "-o", "out/e.bunraku", "--layer", "face", "--value"], "", "finite"),
    ("edit", "--tolerance", ["edit", "in.bunraku", "-o", "out/e.bunraku", "--layer", "face", "--map-color", "#ff0000", "#00ff00", "--tolerance"], "", "finite"),
    ("edit", "--preview-size", ["edit", "in.bunraku", "-o", "out/e.bunraku", "--layer", "face", "--hue", "10", "--preview", "out/s.png", "--preview-size"], "", "positive"),
    ("export", "--verify", ["export", "--to", "cubism", "in.bunraku", "-o", "out/x", "--verify"], "", "nonnegative"),
    ("export", "--max-atlases", ["export", "--to", "cubism", "in.bunraku", "-o", "out/x", "--max-atlases"], "", "positive"),
    ("import", "--max-size", ["import", "model", "-o", "out/imp", "--max-size"], "", "positive"),
    ("render", "--background", ["render", "in.bunraku", "-o", "out/r.png", "--size", "32", "--background"], "", "any"),
]


def _args_plan(rng: random.Random, mclass: str) -> Plan:
    targets = [t for t in ARG_TARGETS if t[1] == mclass and (t[0] != "import" or not reader_missing("cubism3"))]
    targets = targets or [t for t in ARG_TARGETS if t[0] != "import"]  # --max-size needs a sample model
    cmd, flag, head, prefix, rule = rng.choice(targets)
    if flag == "--background":
        value = rng.choice(["#zzzzzz", "nan,0,0", "300,300,300", "-1,0,0", "#ff", "", "none", "#000000"])
    elif rng.random() < 0.5:  # half the draws at the edge the flag's rule draws
        value = rng.choice(EDGE_ARGS.get(rule, NUMBER_ARGS))
    else:
        value = rng.choice(NUMBER_ARGS)
    p = Plan("args", mclass, f"{cmd} {flag}", head + [prefix + value])
    base = {"mesh": ("layer", "layer.png"), "import": ("c3:simple", "model")}.get(cmd, ("bundle", "in.bunraku"))
    p.op("copy", *base)
    x = arg_number(value)
    if x is not None and rule != "any":
        if not math.isfinite(x) or (rule == "positive" and x <= 0) or (rule == "nonnegative" and x < 0):
            p.fail(f"{flag} {value}")
    return p


# ---- PSD

#: the base PSD's canvas (height, width): example.psd is 480 wide, 640 high
PSD_SIZE = (640, 480)


@functools.lru_cache(maxsize=1)
def psd_layers_end() -> int:
    """Where the base PSD's layer and mask section ends (its merged image follows)."""
    data = base_path("psd").read_bytes()
    off = _psd_section_offset(data, "layers")
    return off + 4 + struct.unpack(">I", data[off:off + 4])[0]


PSD_COMMANDS = {
    "decompose": ["decompose", "in.psd", "-o", "out/d"],
    "animate": ["animate", "in.psd", "-o", "out/a.bunraku"],
    "rig": ["rig", "in.psd", "-o", "out/r.bunraku", "--preview", "out/p.gif", "--size", "64"],
}


def _psd_plan(rng: random.Random, mclass: str) -> Plan:
    cmd = rng.choices(sorted(PSD_COMMANDS), weights=[2, 7, 1])[0]  # animate, decompose, rig (the slowest)
    p = Plan("psd", mclass, cmd, list(PSD_COMMANDS[cmd])).op("copy", "psd", "in.psd")
    be = lambda fmt, v: struct.pack(">" + fmt, v).hex()  # noqa: E731 - the PSD is big-endian
    size = base_path("psd").stat().st_size
    if mclass == "depth":
        d = rng.choice([0, 1, 7, 16, 32, 255])
        p.op("patch", "in.psd", 22, be("H", d)).fail(f"header depth {d} over 8-bit data")
    elif mclass == "channels":
        c = rng.choice([0, 1, 2, 5, 56, 65535])
        p.op("patch", "in.psd", 12, be("H", c))
        if c not in range(1, 57):  # the PSD specification allows 1 to 56
            p.fail(f"{c} channels")
    elif mclass == "size":
        v = rng.choice([0, 1, 30001, 300000, 2**31 - 1, 2**32 - 1])
        # the header holds the height (offset 14), then the width (18): a side's product
        # with the other side is what the pixel limit sees
        off, other = rng.choice([(14, PSD_SIZE[1]), (18, PSD_SIZE[0])])
        p.op("patch", "in.psd", off, be("I", v))
        if v == 0 or v > 300000 or v * other > MAX_PIXELS:
            p.fail(f"a canvas side of {v}")
    elif mclass == "mode":
        m = rng.choice([0, 1, 2, 4, 7, 8, 9, 99])
        p.op("patch", "in.psd", 24, be("H", m))
        if m in (0, 2, 99):  # bitmap needs depth 1, indexed a colour table; 99 is no mode
            p.fail(f"colour mode {m} over RGB data")
    elif mclass == "version":
        v = rng.choice([0, 2, 3, 256])
        p.op("patch", "in.psd", 4, be("H", v)).fail(f"PSD version {v}")
    elif mclass == "truncate":
        at = rng.randrange(size)
        p.op("truncate", "in.psd", at)
        if at < psd_layers_end():  # cut inside the layers (not only the merged image after them)
            p.fail("a PSD truncated inside its layers")
    elif mclass == "sections":
        off = rng.choice([26, "resources", "layers"])
        p.op("psd_section_len", "in.psd", off, rng.choice([0xFFFFFFFF, 0x7FFFFFFF, 0, 1]))
    elif mclass == "layer-rect":
        p.op("psd_layer_rect", "in.psd", rng.randrange(4), rng.choice([2**31 - 1, -(2**31), 2**20, -(2**20), 0]))
    elif mclass == "flip":
        for _ in range(rng.randint(1, 16)):
            p.op("patch", "in.psd", rng.randrange(26, min(size, 200_000)), rng.randbytes(rng.randint(1, 4)).hex())
    return p


# ---- images

IMAGE_COMMANDS = {
    "mesh": ["mesh", "img.png", "--json"],
    "mesh-overlay": ["mesh", "img.png", "-o", "out/m.png"],
    "decompose": ["decompose", "img.png", "-o", "out/d", "--decomposer", "single"],
    "edit-replace": ["edit", "in.bunraku", "-o", "out/e.bunraku", "--layer", "hair_back", "--replace", "img.png", "--fit"],
}


def _image_plan(rng: random.Random, mclass: str) -> Plan:
    cmd = rng.choice(sorted(IMAGE_COMMANDS))
    p = Plan("image", mclass, cmd, list(IMAGE_COMMANDS[cmd]))
    p.op("copy", "png" if cmd == "decompose" else "layer", "img.png")
    if cmd == "edit-replace":
        p.op("copy", "bundle", "in.bunraku")
    if mclass == "header":
        w, h = rng.choice([(60000, 60000), (12000, 12000), (65535, 1), (1, 2**31 - 1), (2**31 - 1, 2**31 - 1), (4097, 4097)])
        p.op("png_size", "img.png", w, h)
        if w * h > MAX_PIXELS:  # 65535x1 decodes (a row of the old pixels): only crashes count
            p.fail(f"a PNG claiming {w}x{h}")
    elif mclass == "bomb":
        side = rng.choice([12000, 8192, 4097])
        p.op("png_black", "img.png", side, side).fail(f"an all-black {side}x{side} PNG")
    elif mclass == "jpeg-header":
        side = rng.choice([65000, 30000, 65535])
        p.op("reencode", "img.png", {"format": "JPEG", "mode": "RGB"}).op("jpeg_size", "img.png", side, side)
        p.fail(f"a JPEG claiming {side}x{side}")
    elif mclass == "truncate":
        p.op("truncate_frac", "img.png", rng.random() * 0.95).fail("a truncated image")
    elif mclass == "tiny":
        w, h = rng.choice([(1, 1), (2, 2), (1, 300), (300, 1), (3, 3)])
        # refusing a 1-pixel side and meshing it are both right: only crashes count here
        p.op("image", "img.png", {"size": [w, h], "color": [200, 30, 30, 255]})
    elif mclass == "text-chunk":
        kind = rng.choice(["zTXt", "iTXt", "tEXt-many"])
        p.op("png_chunk", "img.png", kind, rng.choice([64 << 20, 4 << 20]))
    elif mclass == "format":
        spec = rng.choice([{"mode": "I;16"}, {"mode": "P"}, {"mode": "L"}, {"mode": "LA"}, {"mode": "1"},
                           {"format": "JPEG", "mode": "RGB"}, {"format": "JPEG", "mode": "CMYK"}, {"format": "GIF"},
                           {"format": "WEBP"}, {"format": "BMP"}, {"format": "TIFF"}, {"mode": "RGBA", "transparent": True}])
        p.op("reencode", "img.png", spec)
    elif mclass == "garbage":
        kind = rng.choice(["empty", "text", "random"])
        data = {"empty": b"", "text": b"not an image\n", "random": rng.randbytes(500)}[kind]
        p.op("write", "img.png", base64.b64encode(data).decode()).fail(f"an image file that is {kind}")
    elif mclass == "flip":
        for _ in range(rng.randint(1, 8)):
            p.op("patch", "img.png", rng.randrange(33, 4000), rng.randbytes(1).hex())
    return p


# ---- Cubism 3+

def _c3_plan(rng: random.Random, mclass: str) -> Plan:
    # simple is the fastest to import; Mark has the physics and motions (and no pose3)
    name = "Mark" if mclass in ("physics3", "motion3") or (rng.random() < 0.15 and mclass != "pose3") else "simple"
    m = f"in/{name}"
    mj = f"{m}/{name}.model3.json"
    argv = ["import", m, "-o", "out/imp", "--max-size", "512"]
    p = Plan("cubism3", mclass, "import", argv).op("copy", f"c3:{name}", m)
    doc = base_json(f"c3:{name}", f"{name}.model3.json")
    refs = doc["FileReferences"]
    if name == "simple":  # give it the pose3 the sample lacks, and drop the motion it does not ship
        p.op("json_write", f"{m}/{name}.pose3.json", {"Type": "Live2D Pose", "FadeInTime": 0.5, "Groups": [[
            {"Id": "PARTS_01_BODY", "Link": []}, {"Id": "PARTS_01_NECK", "Link": []}]]})
        p.op("json_set", mj, ["FileReferences", "Pose"], f"{name}.pose3.json")
        p.op("json_del", mj, ["FileReferences", "Motions"])
    if mclass in ("model3", "cdi3", "pose3", "physics3", "motion3"):
        rel = {"model3": f"{name}.model3.json", "cdi3": refs.get("DisplayInfo"), "pose3": f"{name}.pose3.json",
               "physics3": refs.get("Physics"), "motion3": "motions/mark_m01.motion3.json"}[mclass]
        if mclass == "pose3":
            d = {"Type": "Live2D Pose", "Groups": [[{"Id": "PARTS_01_BODY", "Link": []}, {"Id": "PARTS_01_NECK", "Link": []}]]}
        else:
            d = base_json(f"c3:{name}", rel)
        if mclass == "motion3":
            first = doc["FileReferences"]["Motions"]["Idle"][0]
            assert first["File"] == rel
        paths = json_paths(d)[1:]
        path = rng.choice(paths)
        kind = rng.choice(["type", "type", "delete", "number", "known"])
        if kind == "known" and mclass == "model3":
            path, new = rng.choice([(("FileReferences", "Textures"), [123]), (("FileReferences", "Motions"), [1, 2]),
                                    (("FileReferences", "Motions"), {"Idle": 5}), (("HitAreas",), 5), (("Version",), 99),
                                    (("FileReferences", "Textures"), []), (("Groups",), [5]), (("FileReferences", "Moc"), 5)])
            p.op("json_set", mj, list(path), new)
        elif kind == "known" and mclass in ("cdi3", "pose3"):
            key = "Parameters" if mclass == "cdi3" else "Groups"
            p.op("json_set", f"{m}/{rel}", [key], rng.choice([5, [5], "x", [[5]], {"a": 1}, None]))
        elif kind == "delete" and isinstance(path[-1], str):
            p.op("json_del", f"{m}/{rel}", list(path))
        elif kind == "number" or kind == "known":
            nums = [q for q in paths if isinstance(json_get(d, q), (int, float))] or paths
            p.op("json_set", f"{m}/{rel}", list(rng.choice(nums)), rng.choice(NUMBERS))
        else:
            p.op("json_set", f"{m}/{rel}", list(path), swap_type(rng, json_get(d, path)))
    elif mclass == "nesting":
        rel = rng.choice([f"{name}.model3.json", refs["DisplayInfo"]])
        where = rng.choice([["Groups"], ["FileReferences", "Textures"], ["Version"], []])
        depth = rng.choice([5000, 100000])
        if where:
            p.op("json_raw", f"{m}/{rel}", where, nested(depth, rng.choice(["list", "dict"])))
        else:
            p.op("write", f"{m}/{rel}", base64.b64encode(nested(depth, "list").encode()).decode())
    elif mclass == "json-text":
        rel = rng.choice([f"{name}.model3.json", refs["DisplayInfo"]])
        p.op("truncate_frac", f"{m}/{rel}", rng.random())
    elif mclass == "outside":
        field_ = rng.choice(["Textures", "Moc", "DisplayInfo", "Pose", "Physics", "Motions"])
        if (field_ == "Physics" and "Physics" not in refs) or (field_ == "Pose" and name != "simple"):
            field_ = "Moc"
        src = {"Textures": refs["Textures"][0], "Moc": refs["Moc"], "DisplayInfo": refs["DisplayInfo"],
               "Pose": f"{name}.pose3.json", "Physics": refs.get("Physics"), "Motions": None}[field_]
        if field_ == "Motions":  # a motion file outside the folder: skipped unread, the model imports
            p.op("json_write", "outside/m.motion3.json", {"Version": 3, "Meta": {"Duration": 1, "Fps": 30, "Loop": True,
                 "CurveCount": 0, "TotalSegmentCount": 0, "TotalPointCount": 0}, "Curves": []})
            p.op("json_set", mj, ["FileReferences", "Motions"], {"Idle": [{"File": "../../outside/m.motion3.json"}]})
            return p
        else:
            absolute = rng.random() < 0.4
            target = str(base_path(f"c3:{name}") / src) if absolute else f"../../outside/{Path(src).name}"
            if not absolute:
                p.op("copy_inner", f"{m}/{src}", f"outside/{Path(src).name}")
            p.op("json_set", mj, ["FileReferences", field_] + ([0] if field_ == "Textures" else []), target)
        p.fail(f"{field_} names a file outside the model's folder")
    elif mclass == "moc3":
        moc = f"{m}/{refs['Moc']}"
        kind = rng.choice(["truncate", "flip", "version", "magic", "counts"])
        if kind == "truncate":
            p.op("truncate_frac", moc, rng.random()).fail("a truncated moc3")
        elif kind == "version":
            p.op("patch", moc, 4, bytes([rng.choice([0, 6, 99, 255])]).hex())
        elif kind == "magic":
            p.op("patch", moc, 0, b"XOC3".hex()).fail("a moc3 without its magic")
        elif kind == "counts":  # the count table sits behind the section offsets (64 + 160 pointers)
            p.op("patch", moc, 64 + 4 * rng.randrange(160), struct.pack("<I", rng.choice([0xFFFFFFFF, 0x7FFFFFFF, 0])).hex())
        else:
            for _ in range(rng.randint(1, 16)):
                p.op("patch", moc, rng.randrange(64, 60000), rng.randbytes(1).hex())
    elif mclass == "atlas":
        tex = f"{m}/{refs['Textures'][0]}"
        kind = rng.choice(["tiny", "black", "truncate", "header"])
        if kind == "tiny":
            # legitimate if poor (the model names no atlas size to check it against): it
            # must import or be refused for giving no layer, never crash
            p.op("image", tex, {"size": [4, 4], "color": [0, 0, 0, 255]})
        elif kind == "black":
            p.op("png_black", tex, 12000, 12000).fail("a 12000x12000 atlas")
        elif kind == "truncate":
            p.op("truncate_frac", tex, rng.random() * 0.9).fail("a truncated atlas")
        else:
            p.op("png_size", tex, 60000, 60000).fail("an atlas claiming 60000x60000")
    return p


# ---- Cubism 2

def _c2_plan(rng: random.Random, mclass: str) -> Plan:
    root = base_path("c2:wanko")
    (mj,) = sorted(root.rglob("*.model.json"))
    rel = mj.relative_to(root).as_posix()
    p = Plan("cubism2", mclass, "import", ["import", "in/wanko", "-o", "out/imp", "--max-size", "512"])
    p.op("copy", "c2:wanko", "in/wanko")
    doc = json.loads(mj.read_text(encoding="utf-8"))
    f = f"in/wanko/{rel}"
    if mclass == "model-json":
        paths = json_paths(doc)[1:]
        path = rng.choice(paths)
        if rng.random() < 0.3 and isinstance(path[-1], str):
            p.op("json_del", f, list(path))
        else:
            p.op("json_set", f, list(path), swap_type(rng, json_get(doc, path)) if rng.random() < 0.6 else rng.choice(NUMBERS))
    elif mclass == "nesting":
        p.op("json_raw", f, [rng.choice(sorted(doc))], nested(rng.choice([5000, 100000]), "list"))
    elif mclass == "outside":
        key = rng.choice(["textures", "model"])
        src = doc["textures"][0] if key == "textures" else doc["model"]
        p.op("copy_inner", str(Path(f).parent / src), f"outside/{Path(src).name}")
        target = "../" * (rel.count("/") + 2) + f"outside/{Path(src).name}"
        p.op("json_set", f, [key] + ([0] if key == "textures" else []), target).fail(f"{key} outside the model folder")
    elif mclass == "moc":
        moc = str(Path(f).parent / doc["model"])
        if rng.random() < 0.5:
            p.op("truncate_frac", moc, rng.random()).fail("a truncated moc")
        else:
            for _ in range(rng.randint(1, 16)):
                p.op("patch", moc, rng.randrange(8, 20000), rng.randbytes(1).hex())
    return p


READERS = {  # reader: (mutation classes, plan function)
    "bundle": (("delete", "type", "number", "canvas", "nesting", "string", "path", "symlink", "accessor", "rigbin", "texture"), _bundle_plan),
    "args": (("--set", "--size", "--fps", "--frames", "--budget", "--seed", "--hue", "--saturation", "--value", "--tolerance",
              "--preview-size", "--verify", "--max-atlases", "--max-size", "--background"), _args_plan),
    "psd": (("depth", "channels", "size", "mode", "version", "truncate", "sections", "layer-rect", "flip"), _psd_plan),
    "image": (("header", "bomb", "jpeg-header", "truncate", "tiny", "text-chunk", "format", "garbage", "flip"), _image_plan),
    "cubism3": (("model3", "cdi3", "pose3", "physics3", "motion3", "nesting", "json-text", "outside", "moc3", "atlas"), _c3_plan),
    "cubism2": (("model-json", "nesting", "outside", "moc"), _c2_plan),
}
#: inputs per turn of the round-robin: the bundle reader has the most fields and commands
WEIGHTS = {"bundle": 3, "args": 2, "image": 2, "cubism3": 2, "psd": 2, "cubism2": 1}
#: a valid input per reader and command: it must come out clean (no false positives)
CONTROLS = {
    "bundle": sorted(BUNDLE_COMMANDS),
    "args": ["render", "mesh", "import"],
    "psd": sorted(PSD_COMMANDS),
    "image": sorted(IMAGE_COMMANDS),
    "cubism3": ["simple", "Mark"],
    "cubism2": ["wanko"],
}


def reader_missing(reader: str) -> str | None:
    """Why a reader cannot run on this machine (None when it can)."""
    if reader == "cubism3" and not (SAMPLES / "simple").is_dir():
        return f"{SAMPLES}/simple is absent: the Cubism 3+ samples are needed"
    if reader == "cubism2" and not (CUBISM2_CACHE / CUBISM2_PACKAGE).is_dir():
        return (f"{CUBISM2_CACHE / CUBISM2_PACKAGE} is absent: fetch it once with "
                f"`bunraku corpus fetch live2d-widget-model-wanko` (needs the network)")
    return None


def control_plan(reader: str, which: str) -> Plan:
    """The unmutated input of ``reader`` run through one command."""
    if reader == "bundle":
        return Plan(reader, "control", which, list(BUNDLE_COMMANDS[which])).op("copy", "bundle", "in.bunraku")
    if reader == "args":
        argv = {"render": ["render", "in.bunraku", "-o", "out/r.png", "--size", "64", "--set", "ParamAngleX=30"],
                "mesh": ["mesh", "layer.png", "--json", "--budget", "60"],
                "import": ["import", "model", "-o", "out/imp", "--max-size", "256"]}[which]
        p = Plan(reader, "control", which, argv)
        return p.op(*{"render": ("copy", "bundle", "in.bunraku"), "mesh": ("copy", "layer", "layer.png"),
                      "import": ("copy", "c3:simple", "model")}[which])
    if reader == "psd":
        return Plan(reader, "control", which, list(PSD_COMMANDS[which])).op("copy", "psd", "in.psd")
    if reader == "image":
        p = Plan(reader, "control", which, list(IMAGE_COMMANDS[which]))
        p.op("copy", "png" if which == "decompose" else "layer", "img.png")
        return p.op("copy", "bundle", "in.bunraku") if which == "edit-replace" else p
    if reader == "cubism3":
        return Plan(reader, "control", "import", ["import", f"in/{which}", "-o", "out/imp", "--max-size", "512"]).op(
            "copy", f"c3:{which}", f"in/{which}")
    return Plan(reader, "control", "import", ["import", "in/wanko", "-o", "out/imp", "--max-size", "512"]).op(
        "copy", "c2:wanko", "in/wanko")


def generate(seed: int, count: int, readers: list[str], controls: bool = True) -> list[dict]:
    """The cases of a run: the controls, then ``count`` mutated inputs spread over the
    readers round-robin by :data:`WEIGHTS` (and over each reader's mutation classes in turn)."""
    cases: list[dict] = []
    if controls:
        for r in readers:
            for which in CONTROLS[r]:
                if r == "args" and which == "import" and reader_missing("cubism3"):
                    continue  # it imports a sample model
                cases.append(control_plan(r, which).to_dict(len(cases)))
    turn = [r for r in readers for _ in range(WEIGHTS[r])]
    seen = dict.fromkeys(readers, 0)
    for i in range(count):
        r = turn[i % len(turn)]
        classes, fn = READERS[r]
        k = seen[r]
        seen[r] += 1
        rng = random.Random(f"{seed}:{r}:{k}")
        cases.append(fn(rng, classes[k % len(classes)]).to_dict(len(cases)))
    return cases


# --------------------------------------------------------------------------- building a case

def _json_edit(path: Path, fn) -> None:
    doc = json.loads(path.read_text(encoding="utf-8"))
    doc = fn(doc)
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc, ensure_ascii=False), encoding="utf-8")


def _parent(doc, keys):
    """The container that holds (or, for an object, may take) ``keys[-1]``; None when an
    earlier op removed the path."""
    try:
        parent = json_get(doc, keys[:-1])
    except (KeyError, IndexError, TypeError):
        return None
    last = keys[-1]
    if isinstance(parent, dict) and isinstance(last, str):
        return parent
    if isinstance(parent, list) and isinstance(last, int) and -len(parent) <= last < len(parent):
        return parent
    return None


def _set(doc, keys, value):
    if not keys:
        return value
    parent = _parent(doc, keys)
    if parent is not None:
        parent[keys[-1]] = value
    return doc


def _del(doc, keys):
    parent = _parent(doc, keys)
    if parent is not None and (not isinstance(parent, dict) or keys[-1] in parent):
        del parent[keys[-1]]
    return doc


def _raw(doc, keys, raw: str) -> str:
    marker = "\u0001FUZZRAW\u0001"
    text = json.dumps(_set(doc, keys, marker), ensure_ascii=False)
    return text.replace(json.dumps(marker), raw, 1)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _png_black(w: int, h: int) -> bytes:
    """An all-black 1-bit greyscale PNG: a few hundred KB that decode to w*h pixels."""
    row = b"\x00" + b"\x00" * ((w + 7) // 8)
    comp = zlib.compressobj(9)
    body = b"".join(comp.compress(row) for _ in range(h)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", body) + _png_chunk(b"IEND", b"")


def _png_set_size(data: bytes, w: int, h: int) -> bytes:
    """The PNG with its IHDR claiming w x h (CRC fixed, pixels untouched)."""
    ihdr = struct.pack(">II", w, h) + data[24:29]
    return data[:8] + _png_chunk(b"IHDR", ihdr) + data[33:]


def _png_add_chunk(data: bytes, kind: str, size: int) -> bytes:
    """A text chunk that inflates to ``size`` bytes (or many small ones), before IEND."""
    if kind == "zTXt":
        chunks = _png_chunk(b"zTXt", b"Comment\x00\x00" + zlib.compress(b"A" * size, 9))
    elif kind == "iTXt":
        chunks = _png_chunk(b"iTXt", b"Comment\x00\x01\x00en\x00\x00" + zlib.compress(b"\xff\xfe" * (size // 2), 9))
    else:
        chunks = b"".join(_png_chunk(b"tEXt", b"k%d\x00" % i + b"v" * 100) for i in range(2000))
    return data[:-12] + chunks + data[-12:]


def _jpeg_set_size(data: bytes, w: int, h: int) -> bytes:
    """The JPEG with its first SOF marker claiming w x h."""
    i = 2
    while i + 9 < len(data):
        marker, length = data[i + 1], struct.unpack(">H", data[i + 2:i + 4])[0]
        if marker in (0xC0, 0xC1, 0xC2):
            return data[:i + 5] + struct.pack(">HH", h, w) + data[i + 9:]
        i += 2 + length
    return data


def _reencode(path: Path, spec: dict) -> None:
    from PIL import Image

    with Image.open(path) as im:
        im = im.convert("RGBA")
    if "resize" in spec:
        dw, dh = spec["resize"]
        im = im.resize((max(1, im.width + dw), max(1, im.height + dh)))
    if spec.get("transparent"):
        im.putalpha(0)
    mode = spec.get("mode")
    if mode == "I;16":
        im = im.convert("L").point(lambda v: v * 257, "I").convert("I;16")
    elif mode:
        im = im.convert(mode)
    fmt = spec.get("format", "PNG")
    if fmt == "GIF":
        im = im.convert("P")
    im.save(path, format=fmt)


def _psd_section_offset(data: bytes, which) -> int:
    if which == 26:
        return 26
    cm = struct.unpack(">I", data[26:30])[0]
    res = 30 + cm
    if which == "resources":
        return res
    return res + 4 + struct.unpack(">I", data[res:res + 4])[0]


def _psd_layer_rect(data: bytes, field_: int, value: int) -> bytes:
    """The first layer record's top/left/bottom/right (``field_`` 0..3) set to ``value``."""
    lm = _psd_section_offset(data, "layers")
    off = lm + 4 + 4 + 2 + 4 * field_
    return data[:off] + struct.pack(">i", value) + data[off + 4:]


def build(case: dict, root: Path) -> None:
    """Materialize a case's inputs under ``root`` (a fresh folder)."""
    root.mkdir(parents=True)
    (root / "out").mkdir()
    for op in case["ops"]:
        kind, args = op[0], op[1:]
        if kind == "copy":
            src, dest = base_path(args[0]), root / args[1]
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copytree(src, dest) if src.is_dir() else shutil.copyfile(src, dest)
            continue
        f = root / args[0]
        if kind in ("copy_inner", "move"):
            dest = root / args[1]
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(f, dest) if kind == "move" else shutil.copyfile(f, dest)
            continue
        f.parent.mkdir(parents=True, exist_ok=True)
        if kind == "json_set":
            _json_edit(f, lambda d: _set(d, args[1], args[2]))
        elif kind == "json_del":
            _json_edit(f, lambda d: _del(d, args[1]))
        elif kind == "json_raw":
            _json_edit(f, lambda d: _raw(d, args[1], args[2]))
        elif kind == "json_write":
            f.write_text(json.dumps(args[1]), encoding="utf-8")
        elif kind == "write":
            f.write_bytes(base64.b64decode(args[1]))
        elif kind == "canary":
            f.write_bytes(CANARY + b"\n")
        elif kind == "truncate":
            with open(f, "r+b") as fh:
                fh.truncate(args[1])
        elif kind == "truncate_frac":
            f.write_bytes(f.read_bytes()[: int(f.stat().st_size * args[1])])
        elif kind == "patch":
            data = bytearray(f.read_bytes())
            patch = bytes.fromhex(args[2])
            off = min(args[1], max(0, len(data) - len(patch)))
            data[off:off + len(patch)] = patch
            f.write_bytes(bytes(data))
        elif kind == "symlink":
            if f.exists() or f.is_symlink():
                shutil.rmtree(f) if f.is_dir() and not f.is_symlink() else f.unlink()
            os.symlink(args[1], f)
        elif kind == "png_size":
            f.write_bytes(_png_set_size(f.read_bytes(), args[1], args[2]))
        elif kind == "png_black":
            f.write_bytes(_png_black(args[1], args[2]))
        elif kind == "png_chunk":
            f.write_bytes(_png_add_chunk(f.read_bytes(), args[1], args[2]))
        elif kind == "jpeg_size":
            f.write_bytes(_jpeg_set_size(f.read_bytes(), args[1], args[2]))
        elif kind == "reencode":
            _reencode(f, args[1])
        elif kind == "image":
            from PIL import Image

            Image.new("RGBA", tuple(args[1]["size"]), tuple(args[1]["color"])).save(f, format="PNG")
        elif kind == "psd_section_len":
            data = f.read_bytes()
            off = _psd_section_offset(data, args[1])
            f.write_bytes(data[:off] + struct.pack(">I", args[2]) + data[off + 4:])
        elif kind == "psd_layer_rect":
            f.write_bytes(_psd_layer_rect(f.read_bytes(), args[1], args[2]))
        else:
            raise ValueError(f"unknown op {kind}")


def disk_size(root: Path) -> int:
    """Bytes the inputs really take (a sparse file counts what is allocated)."""
    total = 0
    for dirpath, _, files in os.walk(root):
        if Path(dirpath).name == "out" and Path(dirpath).parent == root:
            continue
        for n in files:
            st = os.lstat(os.path.join(dirpath, n))
            total += min(st.st_size, st.st_blocks * 512)
    return total


# --------------------------------------------------------------------------- the worker

class _Timeout(BaseException):
    """Raised by the alarm inside ``main``: a BaseException so no ``except Exception`` eats it."""


def _on_alarm(signum, frame):
    raise _Timeout()


def _frames(tb) -> tuple[str, str]:
    """(last frame inside bunraku/, last frame) of a traceback, as ``file:line``."""
    ours, last = "", ""
    for fr in traceback.extract_tb(tb):
        name = fr.filename
        loc = f"{name}:{fr.lineno}"
        if "/bunraku/" in name and "/site-packages/" not in name:
            ours = "bunraku/" + name.split("/bunraku/", 1)[1] + f":{fr.lineno}"
        last = loc
    return ours, last


def _peak_rss() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def _reset_peak_rss() -> bool:
    """Start a new peak-RSS window (Linux); False where the peak cannot be reset."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return False
    return True


def _strict_json(text: str) -> str | None:
    """Why ``text`` is not strict JSON (NaN/Infinity tokens included), or None."""
    def refuse(tok):
        raise ValueError(f"{tok} token")
    try:
        json.loads(text, parse_constant=refuse)
    except ValueError as e:
        return f"stdout is not strict JSON: {str(e)[:80]}"
    return None


def _canary_in(out: Path) -> str | None:
    for dirpath, _, files in os.walk(out):
        for n in files:
            p = Path(dirpath) / n
            try:
                if not p.is_symlink() and CANARY in p.read_bytes():
                    return f"output {p.relative_to(out.parent)} holds a file from outside the input"
            except OSError:
                continue
    return None


ERROR_LINE = re.compile(r"^bunraku: error: \S")
USAGE_LINE = re.compile(r"^bunraku( [\w-]+)*: error: ")
IMPORT_LINE = re.compile(r"^[\w.-]+: (skipped, .+|cubism\d.*)$|^imported \d+ of \d+ models")


def classify(case: dict, rc, out: str, err: str, exc: tuple | None, root: Path) -> tuple[str, str]:
    """(class, reason) of one finished case (see the module docstring)."""
    if exc is not None:
        kind, ours, last, msg = exc
        oom = "MemoryError" in kind or re.search(r"[Ii]nsufficient memory|[Ff]ailed to allocate|out of memory", msg)
        cls = "hang" if kind == "_Timeout" else "memory" if oom else "crash"
        return cls, f"{kind} at {ours or last}: {msg}"
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip()]
    if "Traceback (most recent call last)" in err:
        return "crash", f"a traceback on stderr (exit {rc})"
    command = case["argv"][0]
    if rc == 0:
        if case["must_fail"]:
            return "wrong", f"exit 0 on invalid input ({case['must_fail']})"
        if case["argv"][:2] in (["pose", "--json"], ["info", "--json"]):
            why = _strict_json(out)
            if why:
                return "wrong", why
        return ("wrong", _canary_in(root / "out")) if _canary_in(root / "out") else ("clean", "")
    if rc == 1 and command == "import":
        bad = [ln for ln in out.splitlines() if not IMPORT_LINE.match(ln)]
        if bad or lines:
            return "wrong", f"import exit 1 with {len(bad)} unexpected stdout and {len(lines)} stderr lines"
        return "clean", "skipped"
    if rc == 2:
        one = len(lines) == 1 and ERROR_LINE.match(lines[0])
        usage = lines and lines[0].startswith("usage: ") and USAGE_LINE.match(lines[-1])
        if not (one or usage):
            return "wrong", f"exit 2 with {len(lines)} stderr lines (first: {lines[0][:60]!r})" if lines else "exit 2 with no message"
        left = [o for o in case["outputs"] if (root / o).exists()]
        if left:
            return "wrong", f"failed but left {left[0]} behind"
        return "clean", "refused"
    return "crash", f"exit code {rc}"


def run_case(case: dict, root: Path, main, limit: float) -> dict:
    """Build and run one case in this process; the result is JSON-able."""
    t0 = time.monotonic()
    build(case, root)
    size = disk_size(root)
    cwd = os.getcwd()
    os.chdir(root)
    saved = sys.stdout, sys.stderr
    fds = os.dup(1), os.dup(2)
    native = open(f"{root}.native", "w+b")  # what C code writes to fds 1 and 2
    os.dup2(native.fileno(), 1)
    os.dup2(native.fileno(), 2)
    sys.stdout, sys.stderr = io.StringIO(), io.StringIO()
    rc, exc = None, None
    measured = _reset_peak_rss()
    signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, limit)
    try:  # everything escaping main is a finding
        rc = main(case["argv"])
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else f"SystemExit({e.code!r})")
    except BaseException as e:
        ours, last = _frames(e.__traceback__)
        exc = (type(e).__name__, ours, last, str(e).splitlines()[0][:200] if str(e) else "")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        out, err = sys.stdout.getvalue(), sys.stderr.getvalue()
        sys.stdout, sys.stderr = saved
        os.dup2(fds[0], 1)
        os.dup2(fds[1], 2)
        os.close(fds[0])
        os.close(fds[1])
        os.chdir(cwd)
    native.seek(0)
    err += native.read().decode("utf-8", "replace")
    native.close()
    os.unlink(native.name)
    peak = _peak_rss() if measured else 0  # else the peak would cover the worker's life
    cls, reason = classify(case, rc, out, err, exc, root)
    if cls == "clean" and peak > case["rss_limit"] and size <= 1 << 20:
        cls, reason = "memory", f"peak RSS {peak / 2**30:.2f} GiB on a {size / 1e3:.0f} KB input"
    return {"id": case["id"], "class": cls, "reason": reason, "rc": rc, "exc": exc,
            "stdout": out[-2000:], "stderr": err[-4000:], "peak_rss": peak, "input_bytes": size,
            "seconds": round(time.monotonic() - t0, 3)}


def worker(result_fd: int, as_limit: int, limit: float) -> None:
    """Read cases (one JSON line each) from stdin, write results to ``result_fd``."""
    import faulthandler
    import resource

    if as_limit:
        resource.setrlimit(resource.RLIMIT_AS, (as_limit, as_limit))
    # a native crash or a hang stuck in C code: the stack goes to the worker's log (a copy
    # of fd 2 made now, as run_case points fds 1 and 2 at each case's own capture file)
    log = os.fdopen(os.dup(2), "w")
    faulthandler.enable(file=log)
    sys.path.insert(0, str(REPO))
    from bunraku.cli import main

    seen: set[str] = set()
    for line in sys.stdin:
        case = json.loads(line)
        # a command's first input in a worker also imports its modules (torch, GL ...)
        cmd_limit = limit if case["argv"][0] in seen else limit * COLD
        seen.add(case["argv"][0])
        faulthandler.dump_traceback_later(cmd_limit + 5, exit=False, file=log)
        try:
            res = run_case(case, Path(case["dir"]), main, cmd_limit)
        except MemoryError:  # while classifying: still this input's doing
            res = {"id": case["id"], "class": "memory", "reason": "MemoryError outside main", "exc": None}
        except Exception as e:  # the fuzzer's own bug (a case it cannot build): shown as such
            _, last = _frames(e.__traceback__)
            res = {"id": case["id"], "class": "crash", "reason": f"fuzz.py could not run the case: {e!r}",
                   "exc": [type(e).__name__, "", last, "fuzz.py"]}
        faulthandler.cancel_dump_traceback_later()
        os.write(result_fd, (json.dumps(res) + "\n").encode())


# --------------------------------------------------------------------------- the pool

class Worker:
    """A worker subprocess running cases one at a time (see :func:`worker`)."""

    def __init__(self, log: Path, as_limit: int, limit: float):
        self.log_path = log
        r, w = os.pipe()
        env = dict(os.environ, **WORKER_ENV, PYTHONPATH=str(REPO))
        self.log = open(log, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker", str(w), str(as_limit), str(limit)],
            stdin=subprocess.PIPE, stdout=self.log, stderr=self.log, pass_fds=(w,), cwd=REPO, env=env)
        os.close(w)
        self.rfile = os.fdopen(r, "rb")
        self.case: dict | None = None
        self.log_start = 0
        self.started = 0.0
        self.done = 0

    def send(self, case: dict) -> None:
        self.case, self.started = case, time.monotonic()
        self.log_start = self.log_path.stat().st_size  # what the worker logs from now on is this case's
        self.proc.stdin.write((json.dumps(case) + "\n").encode())
        self.proc.stdin.flush()

    def log_tail(self, n: int = 4000) -> str:
        """The end of what the worker wrote during its current case (only it writes the log)."""
        with open(self.log_path, "rb") as f:
            f.seek(max(self.log_start, f.seek(0, os.SEEK_END) - n))
            return f.read().decode("utf-8", "replace")

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        for f in (self.proc.stdin, self.rfile, self.log):
            try:
                f.close()
            except OSError:
                pass


def _death(case: dict, w: Worker, hung: bool) -> dict:
    """The result of a case whose worker died or had to be killed."""
    tail = w.log_tail()
    frames = re.findall(r'File "([^"]*/bunraku/[^"]+)", line (\d+)', tail)
    where = f"bunraku/{frames[0][0].split('/bunraku/', 1)[1]}:{frames[0][1]}" if frames else ""
    rc = w.proc.returncode
    if hung:
        cls, kind = "hang", "watchdog"
    elif re.search(r"MemoryError|bad_alloc|Cannot allocate memory|out of memory", tail) or rc == -signal.SIGKILL:
        cls, kind = "memory", "worker died out of memory"
    else:
        cls, kind = "crash", f"worker died (signal {-rc})" if rc and rc < 0 else f"worker exited {rc}"
    return {"id": case["id"], "class": cls, "reason": f"{kind} at {where or 'native code'}",
            "rc": rc, "exc": [kind, where, "", ""], "stdout": "", "stderr": tail[-2000:], "peak_rss": 0,
            "input_bytes": 0, "seconds": round(time.monotonic() - w.started, 3)}


class Runner:
    """One worker kept alive for cases run one at a time, replaced when it dies or hangs
    (the property-based tests drive it with hypothesis-generated cases)."""

    def __init__(self, workdir: Path, limit: float = 30.0, as_limit_mb: int = 4096, rss_limit_mb: int = 1536):
        self.workdir, self.limit = workdir, limit
        self.as_limit, self.rss_limit = as_limit_mb << 20, rss_limit_mb << 20
        self.worker: Worker | None = None
        self.n = 0
        workdir.mkdir(parents=True, exist_ok=True)

    def run(self, case: dict) -> dict:
        """Run one case (``dir`` and ``id`` filled in); its folder is left for the caller."""
        import select

        if self.worker is None:
            self.worker = Worker(self.workdir / f"worker-{self.n}.log", self.as_limit, self.limit)
        self.n += 1
        w = self.worker
        w.send(dict(case, id=self.n, dir=str(self.workdir / f"case-{self.n}"), rss_limit=self.rss_limit))
        ready, _, _ = select.select([w.rfile], [], [], self.limit * COLD + 30)
        line = w.rfile.readline() if ready else b""
        if line:
            return json.loads(line)
        if not ready:
            w.kill()
        else:
            w.proc.wait()
        res = _death(w.case, w, hung=not ready)
        w.kill()
        self.worker = None
        return res

    def close(self) -> None:
        if self.worker is not None:
            self.worker.proc.stdin.close()
            self.worker.proc.wait(timeout=30)
            self.worker.kill()
            self.worker = None


def run_cases(cases: list[dict], workdir: Path, jobs: int, limit: float, as_limit: int,
              rss_limit: int, recycle: int = 200, on_result=None, budget: float | None = None) -> dict[int, dict]:
    """Run every case in ``jobs`` workers; returns {case id: result}. ``on_result(case,
    result, done)`` is called as each finishes (``done``: how many have). Past ``budget``
    seconds no new case starts (the ones left out have no result)."""
    stop_at = time.monotonic() + budget if budget else math.inf
    workdir.mkdir(parents=True, exist_ok=True)
    pending = list(reversed(cases))
    results: dict[int, dict] = {}
    sel = selectors.DefaultSelector()
    workers: list[Worker] = []
    nlog = 0

    def spawn() -> Worker:
        nonlocal nlog
        nlog += 1
        w = Worker(workdir / f"worker-{nlog}.log", as_limit, limit)
        sel.register(w.rfile, selectors.EVENT_READ, w)
        workers.append(w)
        return w

    def retire(w: Worker) -> None:
        sel.unregister(w.rfile)
        workers.remove(w)
        w.kill()

    def feed(w: Worker) -> None:
        if pending and time.monotonic() < stop_at:
            case = pending.pop()
            w.send(dict(case, dir=str(workdir / f"case-{case['id']}"), rss_limit=rss_limit))
        else:
            w.case = None

    def finish(w: Worker, res: dict) -> None:
        results[res["id"]] = res
        if on_result:
            on_result(w.case, res, len(results))

    try:
        for _ in range(min(jobs, len(cases))):
            feed(spawn())
        while any(w.case for w in workers):
            for key, _ in sel.select(timeout=1.0):
                w = key.data
                line = w.rfile.readline()
                if not line:  # died
                    w.proc.wait()
                    finish(w, _death(w.case, w, hung=False))
                    retire(w)
                    feed(spawn())
                    continue
                finish(w, json.loads(line))
                w.done += 1
                if w.done >= recycle:
                    retire(w)
                    w = spawn()
                feed(w)
            for w in list(workers):
                if w.case and time.monotonic() - w.started > limit * COLD + 30:
                    w.kill()
                    finish(w, _death(w.case, w, hung=True))
                    sel.unregister(w.rfile)
                    workers.remove(w)
                    feed(spawn())
    finally:
        for w in list(workers):
            w.proc.stdin.close()
            w.proc.wait(timeout=30)
            w.kill()
    return results


# --------------------------------------------------------------------------- the report

def finding_key(case: dict, res: dict) -> str:
    """Crashes, hangs and memory blow-ups by (command, class, exception, last bunraku
    frame); wrong successes by (command, reason without numbers)."""
    cmd = case["argv"][0] + (f" --to {case['argv'][2]}" if case["argv"][0] == "export" else "")
    if res["class"] == "wrong":
        return f"{cmd} | wrong | {re.sub(r'[0-9]+', 'N', res['reason'][:90])}"
    exc = res.get("exc")
    if exc:
        return f"{cmd} | {res['class']} | {exc[0]} at {exc[1] or exc[2]}"
    return f"{cmd} | {res['class']} | {res['reason']}"


def repro_script(case: dict) -> str:
    argv = " ".join(_shquote(a) for a in case["argv"])
    return ("#!/bin/sh\n# rerun this finding (BUNRAKU_REPO: the checkout to test, PYTHON: its interpreter)\n"
            "cd \"$(dirname \"$0\")\" && rm -rf out && mkdir out && "
            f"PYTHONPATH=\"${{BUNRAKU_REPO:-{REPO}}}\" \"${{PYTHON:-python}}\" -m bunraku {argv}\n")


def _shquote(s: str) -> str:
    return s if re.fullmatch(r"[\w./=:+,-]+", s) else "'" + s.replace("'", "'\\''") + "'"


def summarize(cases: list[dict], results: dict[int, dict]) -> tuple[dict, list[dict]]:
    """The table {reader: {mclass: {class: n}}} and the deduplicated findings."""
    table: dict[str, dict[str, dict[str, int]]] = {}
    findings: dict[str, dict] = {}
    for case in cases:
        res = results.get(case["id"])
        if res is None:
            continue
        row = table.setdefault(case["reader"], {}).setdefault(case["mclass"], dict.fromkeys(CLASSES, 0))
        row[res["class"]] += 1
        if res["class"] == "clean":
            continue
        key = finding_key(case, res)
        f = findings.setdefault(key, {"key": key, "class": res["class"], "count": 0, "case": case["id"],
                                       "reader": case["reader"], "mclass": case["mclass"], "argv": case["argv"],
                                       "reason": res["reason"], "stderr": res.get("stderr", "")[-600:],
                                       "control": case["mclass"] == "control"})
        f["count"] += 1
        f["control"] = f["control"] or case["mclass"] == "control"
    return table, sorted(findings.values(), key=lambda f: (BAD.index(f["class"]), -f["count"], f["key"]))


def seconds_by_command(cases: list[dict], results: dict[int, dict]) -> dict[str, float]:
    """Mean seconds a case of each (reader, command) took: for sizing long runs."""
    acc: dict[str, list[float]] = {}
    for case in cases:
        res = results.get(case["id"])
        if res and "seconds" in res:
            acc.setdefault(f"{case['reader']} {case['command']}", []).append(res["seconds"])
    return {k: round(sum(v) / len(v), 2) for k, v in sorted(acc.items())}


def format_table(table: dict) -> str:
    lines = [f"{'reader':<9} {'mutation':<14} " + " ".join(f"{c:>6}" for c in CLASSES)]
    totals = dict.fromkeys(CLASSES, 0)
    for reader, rows in table.items():
        for mclass, row in rows.items():
            lines.append(f"{reader:<9} {mclass:<14} " + " ".join(f"{row[c]:>6}" for c in CLASSES))
            for c in CLASSES:
                totals[c] += row[c]
    lines.append(f"{'total':<24} " + " ".join(f"{totals[c]:>6}" for c in CLASSES))
    return "\n".join(lines)


def run(seed: int, count: int, readers: list[str] | None, out: Path, jobs: int = 2, limit: float = 30.0,
        as_limit_mb: int = 4096, rss_limit_mb: int = 1536, controls: bool = True, quiet: bool = False,
        budget: float | None = None) -> dict:
    """A whole fuzzing run: generate, execute, keep reproducers, write ``report.json``.
    ``budget``: seconds after which no new case starts (``not_run`` counts those left)."""
    readers = readers or list(READERS)
    skipped = {r: why for r in readers if (why := reader_missing(r))}
    live = [r for r in readers if r not in skipped]
    for r, why in skipped.items():
        print(f"fuzz: skipping reader {r}: {why}", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "work"
    shutil.rmtree(work, ignore_errors=True)
    shutil.rmtree(out / "repro", ignore_errors=True)
    cases = generate(seed, count, live, controls) if live else []
    by_id = {c["id"]: c for c in cases}
    kept: set[str] = set()
    t0 = time.monotonic()

    def on_result(case, res, done):
        root = Path(case["dir"])
        key = finding_key(by_id[res["id"]], res) if res["class"] != "clean" else None
        if key and key not in kept and root.is_dir():
            mclass = re.sub(r"[^\w-]", "", case["mclass"])
            kept.add(key)
            dest = out / "repro" / f"{len(kept):03d}-{case['reader']}-{mclass}-{case['id']}"
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.rmtree(root / "out", ignore_errors=True)
            os.rename(root, dest)
            (dest / "case.json").write_text(json.dumps({k: v for k, v in case.items() if k != "dir"}, indent=1))
            (dest / "result.json").write_text(json.dumps(res, indent=1))
            (dest / "repro.sh").write_text(repro_script(case))
            res["repro"] = str(dest)
        else:
            shutil.rmtree(root, ignore_errors=True)
        if not quiet and (done % 50 == 0 or res["class"] != "clean"):
            print(f"[{done}/{len(cases)}] case {res['id']} {case['reader']}/{case['mclass']} {case['command']}: "
                  f"{res['class']} {res['reason'][:120]}", file=sys.stderr)

    results = run_cases(cases, work, jobs, limit, as_limit_mb << 20, rss_limit_mb << 20, on_result=on_result,
                        budget=budget)
    elapsed = time.monotonic() - t0
    table, findings = summarize(cases, results)
    for f in findings:
        f["repro"] = results[f["case"]].get("repro", "")
    shutil.rmtree(work, ignore_errors=True)
    report = {"seed": seed, "count": count, "readers": live, "skipped_readers": skipped, "cases": len(cases),
              "not_run": len(cases) - len(results),
              "seconds": round(elapsed, 1), "inputs_per_second": round(len(results) / elapsed, 2) if elapsed else 0,
              "jobs": jobs, "time_limit_s": limit, "as_limit_mb": as_limit_mb, "rss_limit_mb": rss_limit_mb,
              "seconds_by_command": seconds_by_command(cases, results), "table": table, "findings": findings}
    (out / "report.json").write_text(json.dumps(report, indent=1))
    if not quiet:
        print(format_table(table))
        print(f"\n{len(results)} of {len(cases)} cases in {elapsed:.0f} s ({report['inputs_per_second']} inputs/s, {jobs} jobs); "
              f"{len(findings)} distinct findings")
        for f in findings:
            print(f"  {f['class']:<6} x{f['count']:<4} {f['key']}\n         {f['reason'][:160]}\n         {f['repro']}")
    return report


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--worker"]:
        worker(int(argv[1]), int(argv[2]), float(argv[3]))
        return 0
    ap = argparse.ArgumentParser(prog="fuzz.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--count", type=int, default=200, help="mutated inputs (controls come on top)")
    ap.add_argument("--readers", default=",".join(READERS), help=f"comma-separated subset of {','.join(READERS)}")
    ap.add_argument("--out", required=True, type=Path, help="report folder (report.json, repro/)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds an input may run (default 30; three times that for a command's first input in a worker)")
    ap.add_argument("--as-limit-mb", type=int, default=4096, help="address-space limit of a worker (default 4096)")
    ap.add_argument("--rss-limit-mb", type=int, default=1536, help="peak RSS allowed on an input of <= 1 MB")
    ap.add_argument("--no-controls", action="store_true", help="leave out the unmutated control inputs")
    ap.add_argument("--budget", type=float, default=None, help="seconds after which no new input starts")
    args = ap.parse_args(argv)
    readers = [r for r in args.readers.split(",") if r]
    unknown = [r for r in readers if r not in READERS]
    if unknown:
        ap.error(f"unknown reader(s) {', '.join(unknown)}; known: {', '.join(READERS)}")
    report = run(args.seed, args.count, readers, args.out, args.jobs, args.timeout, args.as_limit_mb,
                 args.rss_limit_mb, not args.no_controls, budget=args.budget)
    return 1 if report["not_run"] or any(f["class"] in BAD for f in report["findings"]) else 0


if __name__ == "__main__":
    sys.exit(main())
