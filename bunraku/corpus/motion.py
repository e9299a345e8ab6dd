"""Real parameter curves from Live2D motion files: Cubism 2 ``.mtn`` and Cubism 3+
``.motion3.json``, sampled at a fixed frame rate. The source of the paper's "motion
replacement" augmentation (:func:`bunraku.corpus.augment.motion_values`).

Times in seconds; values in each parameter's own units. Only ``Parameter`` curves are
kept (part-opacity and model curves are not parameters); ids keep their file spelling
(map them with ``bunraku.rig.parameters.canonical_id``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bunraku.corpus.source import SourceError

#: Frame rates and lengths a motion may have (real ones: 30 fps, seconds long). A motion
#: is sampled into one array per curve, so its frame count bounds memory and time.
MAX_FPS = 1000.0
MAX_FRAMES = 100_000


def _fps(value: object, path: Path) -> float:
    """A frame rate as a float in (0, MAX_FPS]; SourceError otherwise."""
    try:
        fps = float(value)
    except (TypeError, ValueError):
        raise SourceError(f"{path}: bad frame rate {value!r}") from None
    if not 0.0 < fps <= MAX_FPS:  # also refuses NaN
        raise SourceError(f"{path}: frame rate {fps!r} is outside (0, {MAX_FPS:g}]")
    return fps


def _finite(values: np.ndarray, path: Path, what: str) -> np.ndarray:
    if not np.isfinite(values).all():
        raise SourceError(f"{path}: {what} holds a value that is not a finite number")
    return values


@dataclass
class Motion:
    name: str
    fps: float
    curves: dict[str, np.ndarray]  # parameter id -> (F,) values, one per frame

    @property
    def frames(self) -> int:
        return max((c.size for c in self.curves.values()), default=0)


def load_mtn(path: Path) -> Motion:
    """A Cubism 2 ``.mtn``: ``$fps=N`` and ``PARAM_ID=v0,v1,...`` lines (one value a frame)."""
    fps, curves = 30.0, {}
    try:
        text = Path(path).read_text(encoding="utf-8-sig", errors="replace")
    except OSError as e:
        raise SourceError(f"{path}: cannot read ({e.strerror or e})") from None
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        key, sep, val = line.partition("=")
        if not sep:
            continue
        if key == "$fps":
            fps = _fps(val, path)
        elif not key.startswith("$") and not key.startswith("VISIBLE:") and ":" not in key:
            try:
                curves[key] = np.array([float(v) for v in val.split(",") if v.strip()], np.float64)
            except ValueError:
                raise SourceError(f"{path}: bad values for {key}") from None
            _finite(curves[key], path, key)
    return Motion(Path(path).name, fps, {k: v for k, v in curves.items() if v.size})


def _bezier_at(p0, p1, p2, p3, t: np.ndarray) -> np.ndarray:
    """Value of the cubic Bezier (time, value) control points at times ``t``, solving
    time(s) = t by bisection (control times are monotone in Cubism motions)."""
    lo, hi = np.zeros_like(t), np.ones_like(t)
    for _ in range(30):
        s = (lo + hi) / 2
        x = (1 - s) ** 3 * p0[0] + 3 * (1 - s) ** 2 * s * p1[0] + 3 * (1 - s) * s**2 * p2[0] + s**3 * p3[0]
        left = x < t
        lo = np.where(left, s, lo)
        hi = np.where(left, hi, s)
    s = (lo + hi) / 2
    return (1 - s) ** 3 * p0[1] + 3 * (1 - s) ** 2 * s * p1[1] + 3 * (1 - s) * s**2 * p2[1] + s**3 * p3[1]


def sample_segments(seg: list[float], times: np.ndarray) -> np.ndarray:
    """A motion3 ``Segments`` array evaluated at ``times``: the first point, then per
    segment a type (0 linear, 1 Bezier, 2 stepped, 3 inverse stepped) and its points."""
    out = np.full(times.shape, float(seg[1]))
    p = (float(seg[0]), float(seg[1]))
    i = 2
    while i < len(seg):
        kind = int(seg[i])
        if kind == 1:
            c1, c2, q = (seg[i + 1], seg[i + 2]), (seg[i + 3], seg[i + 4]), (seg[i + 5], seg[i + 6])
            i += 7
        else:
            q = (seg[i + 1], seg[i + 2])
            i += 3
        m = (times >= p[0]) & (times <= q[0])
        if m.any():
            t = times[m]
            if kind == 0:
                span = q[0] - p[0]
                out[m] = p[1] + (q[1] - p[1]) * ((t - p[0]) / span if span > 0 else 1.0)
            elif kind == 1:
                out[m] = _bezier_at(p, c1, c2, q, t)
            elif kind == 2:
                out[m] = np.where(t < q[0], p[1], q[1])
            elif kind == 3:
                out[m] = np.where(t > p[0], q[1], p[1])
            else:
                raise ValueError(f"unknown segment type {kind}")
        out[times > q[0]] = q[1]
        p = (float(q[0]), float(q[1]))
    return out


def load_motion3(path: Path) -> Motion:
    from bunraku.corpus.source import read_json

    path = Path(path)
    doc = read_json(path)
    meta = doc.get("Meta") or {}
    if not isinstance(meta, dict):
        raise SourceError(f"{path}: Meta is not an object")
    fps = _fps(meta.get("Fps") or 30.0, path)
    try:
        duration = float(meta.get("Duration") or 0.0)
    except (TypeError, ValueError):
        raise SourceError(f"{path}: Meta.Duration {meta.get('Duration')!r} is not a number") from None
    if not 0.0 <= duration * fps <= MAX_FRAMES:  # also refuses NaN
        raise SourceError(f"{path}: Meta.Duration {duration!r} s at {fps:g} fps is not 0 to {MAX_FRAMES:,} frames")
    curve_list = doc.get("Curves") or []
    if not isinstance(curve_list, list):
        raise SourceError(f"{path}: Curves is not a list")
    try:
        times = np.arange(0.0, duration + 1e-9, 1.0 / fps)
        curves = {}
        for i, c in enumerate(curve_list):
            if not isinstance(c, dict):
                raise SourceError(f"{path}: Curves[{i}] is not an object")
            if c.get("Target") == "Parameter" and isinstance(c.get("Id"), str):
                curves[c["Id"]] = _finite(sample_segments(c["Segments"], times), path, f"Curves[{i}]")
    except (TypeError, ValueError, IndexError, KeyError, OverflowError) as e:
        raise SourceError(f"{path}: malformed motion3 curves ({type(e).__name__}: {e})") from None
    return Motion(Path(path).name, fps, curves)


def load_any(path: Path | str) -> Motion:
    path = Path(path)
    if path.name.lower().endswith(".motion3.json"):
        return load_motion3(path)
    if path.suffix.lower() == ".mtn":
        return load_mtn(path)
    raise SourceError(f"{path}: not a .mtn or .motion3.json motion")


def find_motions(root: Path | str) -> list[Path]:
    root = Path(root)
    return sorted(
        p for p in root.rglob("*") if p.is_file() and (p.suffix.lower() == ".mtn" or p.name.lower().endswith(".motion3.json"))
    )
