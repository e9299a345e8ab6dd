"""The example character's hand-authored rig: one affine motion per (layer, parameter, key).

Each motion is an affine map in canvas pixels; a key's offsets are that map applied to the
rest vertices minus the rest vertices, converted to the shared frame.
"""

from __future__ import annotations

import math

import numpy as np

from bunraku.example.character import HEIGHT, WIDTH, DrawnLayer, crop_box, draw_layers
from bunraku.rig.model import Canvas, Layer, Mesh, Parameter, Rig, Track
from bunraku.rig.parameters import STANDARD, VOCAB_8

HEAD_PIVOT = (240.0, 300.0)  # base of the neck, canvas px
WAIST_PIVOT = (240.0, 470.0)
EYE_LINE = 226.0  # lower lid height the eyes close onto, canvas px
MOUTH_TOP = 266.0

HEAD_MOTIONS = {"head", "eye_l", "eye_r", "lash_l", "lash_r", "mouth"}
UPPER_BODY = HEAD_MOTIONS | {"body", "neck"}


def _affine(a=1.0, b=0.0, c=0.0, d=1.0, tx=0.0, ty=0.0) -> np.ndarray:
    return np.array([[a, b, tx], [c, d, ty]], np.float64)


def _about(m: np.ndarray, pivot) -> np.ndarray:
    """Apply the linear part of ``m`` about ``pivot`` and keep its translation."""
    px, py = pivot
    lin = m[:, :2]
    t = m[:, 2] + np.array([px, py]) - lin @ np.array([px, py])
    return np.concatenate([lin, t[:, None]], axis=1)


def _rotation(deg: float, pivot) -> np.ndarray:
    r = math.radians(deg)
    return _about(_affine(math.cos(r), math.sin(r), -math.sin(r), math.cos(r)), pivot)


def motion(layer: DrawnLayer, param: str, q: float) -> np.ndarray | None:
    """The 2x3 canvas-pixel affine of ``layer`` at value ``q`` of ``param`` (None: no track)."""
    m = layer.motion
    if param == "ParamAngleX" and m in HEAD_MOTIONS:
        t = q / 30.0
        squash = 1.0 - 0.05 * abs(t)
        return _about(_affine(a=squash, tx=18.0 * layer.depth * t), (240.0 + 60.0 * t, 0.0))
    if param == "ParamAngleY" and m in HEAD_MOTIONS:
        t = q / 30.0
        return _about(_affine(d=1.0 - 0.03 * abs(t), ty=-12.0 * layer.depth * t), (0.0, 200.0))
    if param == "ParamAngleZ" and m in HEAD_MOTIONS:
        return _rotation(-0.5 * q, HEAD_PIVOT)
    if param == "ParamBodyAngleX" and m in UPPER_BODY | {"skirt"}:
        t = q / 10.0
        shift = {"skirt": 3.0, "body": 6.0, "neck": 7.0}.get(m, 10.0)
        return _affine(tx=shift * t)
    if param == "ParamBodyAngleZ" and m in UPPER_BODY | {"skirt"}:
        return _rotation(-(0.35 if m == "skirt" else 0.8) * q, WAIST_PIVOT)
    if param == "ParamEyeLOpen" and m in ("eye_l", "lash_l"):
        return _eye_closed(m, q)
    if param == "ParamEyeROpen" and m in ("eye_r", "lash_r"):
        return _eye_closed(m, q)
    if param == "ParamMouthOpenY" and m == "mouth":
        return _about(_affine(d=1.0 + 3.2 * q), (0.0, MOUTH_TOP))
    return None


def _eye_closed(m: str, q: float) -> np.ndarray:
    closed = 1.0 - q  # 1 when the eye is shut
    if m.startswith("lash"):
        # the lid comes down onto the lower eye line and flattens into a closed-eye stroke
        return _about(_affine(d=1.0 - 0.55 * closed, ty=6.0 * closed), (0.0, EYE_LINE))
    return _about(_affine(d=1.0 - 0.92 * closed), (0.0, EYE_LINE))


def grid_mesh(alpha: np.ndarray, box: tuple[int, int, int, int], canvas: Canvas, cells: int = 9) -> Mesh:
    """A quad-grid mesh over the layer box keeping the cells that touch content (alpha > 0)."""
    x0, y0, w, h = box
    step = max(w, h) / cells
    nx, ny = max(1, math.ceil(w / step)), max(1, math.ceil(h / step))
    xs = np.linspace(0, w, nx + 1)
    ys = np.linspace(0, h, ny + 1)
    keep = np.zeros((ny, nx), bool)
    for j in range(ny):
        for i in range(nx):
            a = alpha[int(ys[j]) : max(int(math.ceil(ys[j + 1])), int(ys[j]) + 1),
                      int(xs[i]) : max(int(math.ceil(xs[i + 1])), int(xs[i]) + 1)]
            keep[j, i] = bool(a.any())
    index = -np.ones((ny + 1, nx + 1), np.int64)
    verts, tris = [], []
    for j, i in zip(*np.nonzero(keep)):
        corner = []
        for dj, di in ((0, 0), (0, 1), (1, 1), (1, 0)):
            if index[j + dj, i + di] < 0:
                index[j + dj, i + di] = len(verts)
                verts.append((xs[i + di], ys[j + dj]))
            corner.append(index[j + dj, i + di])
        tris += [(corner[0], corner[1], corner[2]), (corner[0], corner[2], corner[3])]
    local = np.array(verts, np.float64).reshape(-1, 2)
    uvs = local / np.array([w, h])
    return Mesh(canvas.to_frame(local + np.array([x0, y0])), np.array(tris).reshape(-1, 3), uvs)


def _keys(pid: str) -> list[float]:
    p = STANDARD[pid]
    return sorted({p.min, p.default, p.max})


def build_example_rig() -> Rig:
    """The example character as a Rig with tracks for the paper's 8 parameters, each iris
    clipped to its eye white (``Layer.masks``)."""
    canvas = Canvas(WIDTH, HEIGHT)
    drawn = draw_layers()
    layers, tracks = [], []
    for dl in drawn:
        box = crop_box(dl.canvas_rgba)
        x, y, w, h = box
        tex = dl.canvas_rgba[y : y + h, x : x + w].copy()
        mesh = grid_mesh(tex[..., 3], box, canvas)
        # each iris is clipped to its eye white, as a Live2D artist clips it: the lids hide it
        masks = (f"eye_white_{dl.cls[-1]}",) if dl.cls.startswith("eyes/iris_") else ()
        layers.append(Layer(dl.id, dl.name, dl.cls, tex, box, mesh, part=dl.group, masks=masks))
        rest_px = canvas.to_pixels(mesh.vertices)
        for pid in VOCAB_8:
            keys = _keys(pid)
            mats = [motion(dl, pid, q) for q in keys]
            if all(mt is None for mt in mats):
                continue
            offs = []
            for mt in mats:
                moved = rest_px @ mt[:, :2].T + mt[:, 2]
                offs.append((moved - rest_px) / canvas.scale)
            tracks.append(Track(dl.id, pid, keys, np.stack(offs)))
    params = [Parameter(pid, STANDARD[pid].min, STANDARD[pid].default, STANDARD[pid].max, pid[5:]) for pid in VOCAB_8]
    return Rig(canvas, layers, params, tracks, meta={"source": "bunraku built-in example", "licence": "Apache-2.0"})
