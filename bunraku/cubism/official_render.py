"""Render a Cubism 3 model with the *official* Cubism renderer (live2d-py's OpenGL
renderer) offscreen on headless EGL, as a check of our own renderer and exporter.

Three traps (``docs/stack.md``, "The official Cubism renderer"): live2d-py ships private copies of the glvnd
libraries (libOpenGL, libGLX, libGLdispatch in ``live2d_py.libs/``), which never see a
context made through the system EGL; and ``live2d.init()`` must run before EGL is
initialised; and the renderer needs a compatibility-profile context. So the drawing runs in a child process that imports a private copy of the
package whose three libraries are symlinks to the system ones, calls ``live2d.init()``
first, then makes the EGL context. The copy lives in the user cache folder.

Output: (H, W, 4) uint8 **premultiplied** RGBA at the model's canvas size (the renderer
blends premultiplied colour), row 0 at the top.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bunraku.fsio import atomic_dir

SYSTEM_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib", "/lib/x86_64-linux-gnu")
GLVND = ("libOpenGL", "libGLX", "libGLdispatch")


class OfficialRendererUnavailable(RuntimeError):
    """The official renderer cannot start here (no live2d-py, no EGL, no glvnd)."""


def _system_lib(stem: str) -> Path | None:
    for d in SYSTEM_LIB_DIRS:
        p = Path(d) / f"{stem}.so.0"
        if p.exists():
            return p
    return None


def _cache_root() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    try:
        base.mkdir(parents=True, exist_ok=True)
        if os.access(base, os.W_OK):
            return base / "bunraku"
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / f"bunraku-{os.getuid()}"


def private_package() -> Path:
    """A folder holding ``live2d/`` and ``live2d_py.libs/`` (glvnd symlinked to the
    system libraries); made once in the cache folder (a temp folder if that is
    read-only). Safe against two processes making it at once."""
    spec = importlib.util.find_spec("live2d")
    if spec is None or not spec.submodule_search_locations:
        raise OfficialRendererUnavailable("live2d-py is not installed")
    pkg = Path(list(spec.submodule_search_locations)[0])
    libs = pkg.parent / "live2d_py.libs"
    cache = _cache_root() / "live2d-egl"

    def ready() -> bool:
        stamp = cache / "source.txt"
        return stamp.exists() and stamp.read_text() == str(pkg)

    if ready():
        return cache
    try:
        with atomic_dir(cache, overwrite=True, kind="cache") as tmp:
            _build_cache(pkg, libs, tmp)
    except OSError:
        if not ready():  # another process won the race with a good copy: use it
            raise
    return cache


def _build_cache(pkg: Path, libs: Path, tmp: Path) -> None:
    """Fill ``tmp`` with a copy of live2d-py whose glvnd libraries link to the system's."""
    shutil.copytree(pkg, tmp / "live2d", ignore=shutil.ignore_patterns("__pycache__"))
    (tmp / "live2d_py.libs").mkdir()
    for f in sorted(libs.iterdir()) if libs.is_dir() else []:
        stem = next((g for g in GLVND if f.name.startswith(g + "-")), None)
        if stem is None:
            shutil.copy2(f, tmp / "live2d_py.libs" / f.name)
            continue
        sys_lib = _system_lib(stem)
        if sys_lib is None:
            raise OfficialRendererUnavailable(f"system {stem}.so.0 not found (install libopengl0 / libglx0)")
        os.symlink(sys_lib, tmp / "live2d_py.libs" / f.name)
    (tmp / "source.txt").write_text(str(pkg))


def _worker(job_path: str) -> None:
    """Child process: render every pose of the job; writes an .npy per pose."""
    job = json.loads(Path(job_path).read_text())
    out_fd = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # live2d-py prints a banner and logs on stdout
    import live2d  # noqa: E402  (the private copy, first on sys.path)

    live2d.enableLog(False)
    live2d.init()
    import moderngl

    # The renderer uses client-side vertex arrays: it needs a compatibility profile,
    # which glcontext makes when asked for a pre-3.2 version (a core context draws
    # nothing and reports GL_INVALID_OPERATION).
    os.environ["GLCONTEXT_GLVERSION"] = "210"
    ctx = moderngl.create_context(standalone=True, backend="egl")
    w, h = job["size"]
    fbo = ctx.simple_framebuffer((w, h), components=4)
    fbo.use()
    live2d.glInit()
    model = live2d.Model()
    model.LoadModelJson(job["model3"])
    model.Resize(w, h)
    model.SetAutoBreath(False)
    model.SetAutoBlink(False)
    if "physics" in job:
        ph = job["physics"]
        track: dict[str, list[float]] = {pid: [] for pid in ph["outputs"]}
        for f in range(ph["frames"]):
            for pid, values in ph["inputs"].items():
                model.SetParamById(pid, float(values[f]))
            model.UpdatePhysics(float(ph["dt"]))
            for pid in ph["outputs"]:
                track[pid].append(float(model.GetParamValueById(pid)))
        (Path(job["out"]) / "physics.json").write_text(json.dumps(track))
    for i, values in enumerate(job["poses"]):
        model.Update()
        model.ResetAllParameters()
        for pid, v in values.items():
            model.SetParamById(pid, float(v))
        fbo.use()
        ctx.viewport = (0, 0, w, h)
        live2d.clearBuffer(0.0, 0.0, 0.0, 0.0)
        model.Draw()
        ctx.finish()
        img = np.frombuffer(fbo.read(components=4, alignment=1), np.uint8).reshape(h, w, 4)
        np.save(Path(job["out"]) / f"{i:04d}.npy", img[::-1].copy())
    live2d.dispose()
    os.dup2(out_fd, 1)


def render_official(model3: str | Path, poses: list[dict[str, float]], size: tuple[int, int],
                    timeout: float = 300.0) -> list[np.ndarray]:
    """Render ``poses`` ({parameter id: value}, others at default) of the model at
    ``model3``; ``size`` = (width, height) px, the canvas size for a 1:1 comparison."""
    return _run(model3, poses, size, timeout)[0]


def physics_official(model3: str | Path, inputs: dict[str, list[float]], outputs: list[str],
                     dt: float = 1.0 / 60.0, timeout: float = 300.0) -> dict[str, np.ndarray]:
    """Step the model's ``physics3.json`` in the official framework: frame by frame, set
    the ``inputs`` ({parameter id: one value per frame}), advance the physics by ``dt``
    seconds (``UpdatePhysics``) and read the ``outputs``. {output id: (frames,) float64}."""
    frames = len(next(iter(inputs.values()))) if inputs else 0
    job = {"frames": frames, "dt": dt, "inputs": inputs, "outputs": list(outputs)}
    return _run(model3, [], (16, 16), timeout, job)[1]


def _run(model3, poses, size, timeout, physics: dict | None = None):
    pkg = private_package()
    with tempfile.TemporaryDirectory(prefix="bunraku-official-") as tmp:
        job = {"model3": str(Path(model3).resolve()), "poses": poses, "size": list(size), "out": tmp}
        if physics is not None:
            job["physics"] = physics
        jp = Path(tmp) / "job.json"
        jp.write_text(json.dumps(job))
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(pkg)] + [p for p in [env.get("PYTHONPATH")] if p])
        code = "import sys; from bunraku.cubism.official_render import _worker; _worker(sys.argv[1])"
        try:
            r = subprocess.run([sys.executable, "-c", code, str(jp)], env=env, capture_output=True,
                               text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise OfficialRendererUnavailable(f"the official renderer did not finish in {timeout:.0f} s") from None
        if r.returncode != 0:
            tail = (r.stderr or "").strip().splitlines()[-3:]
            raise OfficialRendererUnavailable(
                f"the official renderer failed (exit {r.returncode}): {' | '.join(tail)}")
        images = [np.load(Path(tmp) / f"{i:04d}.npy") for i in range(len(poses))]
        track = None
        if physics is not None:
            track = {k: np.asarray(v, np.float64) for k, v in json.loads((Path(tmp) / "physics.json").read_text()).items()}
        return images, track
