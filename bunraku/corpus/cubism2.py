"""Cubism 2 models (``.model.json`` / ``index.json`` + ``.moc``) through live2d-py's
pure-Python Cubism 2 runtime (``live2d.v2.core``).

The runtime is the reference: every vertex, opacity and draw order the importer uses is
read from it after ``ModelContext.update()``. Frames: vertices in source canvas pixels
(the moc's canvas, x right, y down), UVs in atlas image space with v down (the moc's
own convention; the runtime flips v on load for OpenGL, and we flip it back).

Traps handled here (``docs/corpus-import.md``): the pose file is applied as the
framework's reset (first part of every group shown); meshes the runtime leaves undefined
("outside" their keyform range) come back as ``None``; live2d-py prints a banner on
import and warnings on update, which are captured instead of reaching stdout.
"""

from __future__ import annotations

import contextlib
import io
import os
import resource
from functools import lru_cache
from pathlib import Path

import numpy as np

from bunraku.corpus.source import (
    MissingFile,
    SourceDrawable,
    SourceError,
    SourceModel,
    SourceParameter,
    SourcePart,
    State,
    expect,
    first_line,
    hit_ids,
    model_path,
    motion_files,
    optional_list,
    pose_groups,
    pose_reset,
    read_json,
    read_moc,
    resolve_file,
)

_BLENDS = {0: "normal", 1: "additive", 2: "multiply"}
#: model.json fields naming one file that the importer does not read; they are still
#: checked to stay inside the model's folder.
_OTHER_FILES = ("physics",)


#: Address space a Cubism 2 moc may take while the runtime loads it: a real one needs a
#: few MB, but the pure-Python runtime sizes its lists from the moc's own counts, so a
#: corrupt one asked for 2.4 GB before failing.
LOAD_HEADROOM = 1 << 30


@contextlib.contextmanager
def _headroom(nbytes: int):
    """Cap this process's address space at its present size plus ``nbytes`` for a block
    (an allocation past it raises MemoryError), then restore the limit."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    try:
        with open("/proc/self/statm") as f:
            size = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        yield
        return
    cap = size + nbytes
    if soft != resource.RLIM_INFINITY and soft <= cap:
        yield  # a tighter limit is already in force
        return
    resource.setrlimit(resource.RLIMIT_AS, (cap if hard == resource.RLIM_INFINITY else min(cap, hard), hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


#: Widest draw-order range a Cubism 2 model may claim (the editor's orders run 0 to 1000).
MAX_DRAW_ORDER_SPAN = 10_000


@contextlib.contextmanager
def _draw_order_range(moc_path: Path):
    """The runtime keeps one process-wide draw-order range that every loaded moc widens
    and every later update() loops over: a corrupt moc claiming orders near 2^31 made each
    import after it take 45 s instead of 0.3. Undo what a failed load widened, and
    refuse (SourceError) a moc whose orders are out of range."""
    from live2d.v2.core.draw.idraw_data import IDrawData

    before = IDrawData.totalMinOrder, IDrawData.totalMaxOrder
    try:
        yield
    except BaseException:
        IDrawData.totalMinOrder, IDrawData.totalMaxOrder = before
        raise
    if IDrawData.totalMaxOrder - IDrawData.totalMinOrder > MAX_DRAW_ORDER_SPAN:
        lo, hi = IDrawData.totalMinOrder, IDrawData.totalMaxOrder
        IDrawData.totalMinOrder, IDrawData.totalMaxOrder = before
        raise SourceError(f"{moc_path}: truncated or corrupt moc (draw orders {lo} to {hi})")


@lru_cache(maxsize=1)
def _runtime():
    """live2d-py's Cubism 2 classes, imported with its banner swallowed."""
    with contextlib.redirect_stdout(io.StringIO()):
        from live2d.v2.core.id import Id
        from live2d.v2.core.live2d_model_opengl import Live2DModelOpenGL
    return Live2DModelOpenGL, Id


def is_cubism2_json(doc: dict) -> bool:
    m = doc.get("model")
    return isinstance(m, str) and m.lower().endswith(".moc")


def _pivot_tables(model_impl):
    """Every pivot manager of the model (deformers and meshes)."""
    for part in model_impl.getPartsDataList() or []:
        for d in part.getDeformer() or []:
            mgr = getattr(d, "pivotMgr", None) or getattr(d, "pivotManager", None)
            if mgr is not None:
                yield mgr
        for dd in part.getDrawData() or []:
            if dd.pivotMgr is not None:
                yield dd.pivotMgr


def _check_other_files(doc: dict, base: Path, model_json: Path) -> None:
    """Refuse a model whose unread file fields (physics, expressions) point outside its
    folder or are not file names."""
    for key in _OTHER_FILES:
        if doc.get(key) not in (None, ""):
            model_path(base, doc[key], key, model_json)
    for i, e in enumerate(optional_list(doc, "expressions", f"{model_json}: ")):
        expect(e, dict, f"{model_json}: expressions[{i}]")
        model_path(base, e.get("file"), f"expressions[{i}].file", model_json)


class Cubism2Model(SourceModel):
    """A Cubism 2 model loaded in live2d-py's pure-Python runtime."""

    def __init__(self, model_json: Path):
        model_json = Path(model_json)
        doc = read_json(model_json)
        if not is_cubism2_json(doc):
            raise SourceError(f"{model_json}: not a Cubism 2 model json (no 'model' .moc entry)")
        base = model_json.parent
        moc_path = resolve_file(base, doc["model"], "moc file", model_json, "model")
        textures = [
            resolve_file(base, t, "texture", model_json, f"textures[{i}]")
            for i, t in enumerate(optional_list(doc, "textures", f"{model_json}: "))
        ]
        if not textures:
            raise SourceError(f"{model_json}: lists no textures")
        _check_other_files(doc, base, model_json)
        notes: list[str] = []
        motions = motion_files(doc.get("motions"), "motions", "file", "sound", base, model_json, notes)
        hit = hit_ids(doc, "hit_areas", "id", model_json)
        pose_path = None
        if doc.get("pose") not in (None, ""):
            try:
                pose_path = resolve_file(base, doc["pose"], "pose file", model_json, "pose")
            except MissingFile as e:
                notes.append(f"pose not applied: {e}")
        data = read_moc(moc_path)
        if len(data) < 4 or data[:3] != b"moc":
            raise SourceError(f"{moc_path}: not a Cubism 2 .moc file (no 'moc' magic)")
        Live2DModelOpenGL, Id = _runtime()
        log = io.StringIO()
        try:
            with contextlib.redirect_stdout(log), _headroom(LOAD_HEADROOM), _draw_order_range(moc_path):
                m = Live2DModelOpenGL.loadModel(data, "", create_renderer=False)
        except SourceError:
            raise
        except RuntimeError as e:
            msg = str(e).strip() or type(e).__name__
            if "Unsupported version" in msg:
                msg = f"unknown moc version {data[3]} ({msg})"
            raise SourceError(f"{moc_path}: {msg}") from None
        except Exception as e:  # a truncated or corrupt moc breaks the reader anywhere
            raise SourceError(f"{moc_path}: truncated or corrupt moc ({first_line(e)})") from None
        mi = m.getModelImpl()
        ctx = m.getModelContext()
        self._ctx = ctx
        self._moc_path = moc_path

        keys: dict[str, set[float]] = {}
        for mgr in _pivot_tables(mi):
            for pp in mgr.paramPivotTable or []:
                keys.setdefault(str(pp.getParamID()), set()).update(
                    float(v) for v in pp.getPivotValues()[: pp.getPivotCount()]
                )
        params = []
        for q in mi.getParamDefSet().getParamDefFloatList() or []:
            pid = str(q.getParamID())
            params.append(
                SourceParameter(
                    pid,
                    float(q.getMinValue()),
                    float(q.getDefaultValue()),
                    float(q.getMaxValue()),
                    keys=np.array(sorted(keys.get(pid, ())), np.float64),
                )
            )
        self._param_index = {p.id: ctx.getParamIndex(Id.getID(p.id)) for p in params}

        parts = [SourcePart(str(p.getId())) for p in ctx.partsDataList]
        drawables = []
        index_of = {str(dd.getId()): i for i, dd in enumerate(ctx.drawDataList)}
        for i, (dd, dc) in enumerate(zip(ctx.drawDataList, ctx.drawContextList)):
            uvs = np.asarray(dd.getUvs(), np.float64).reshape(-1, 2).copy()
            uvs[:, 1] = 1.0 - uvs[:, 1]  # the runtime flipped the moc's v (image space) for GL
            tris = np.asarray(dd.getIndexArray(), np.int32).reshape(-1, 3)
            clip = dd.getClipIDList() or []
            drawables.append(
                SourceDrawable(
                    index=i,
                    id=str(dd.getId()),
                    texture=int(dd.getTextureNo()),
                    uvs=uvs,
                    triangles=tris,
                    part=parts[dc.partsIndex].id,
                    masks=[index_of[c] for c in clip if c in index_of],
                    blend=_BLENDS.get(int(dd.colorCompositionType), "normal"),
                )
            )

        if pose_path is not None:
            groups = pose_groups(read_json(pose_path), "parts_visible", "id", "link", pose_path)
            part_index = {p.id: k for k, p in enumerate(parts)}
            for pid, v in pose_reset(groups).items():
                if pid in part_index:
                    ctx.setPartsOpacity(part_index[pid], v)
            notes.append(f"pose {pose_path.name} applied")
        super().__init__(
            path=model_json,
            format="cubism2",
            version=str(data[3]),
            canvas=(float(mi.getCanvasWidth()), float(mi.getCanvasHeight())),
            parameters=params,
            parts=parts,
            drawables=drawables,
            textures=textures,
            hit_areas=hit,
            motions=sorted(set(motions)),
            notes=notes,
        )
        warn = log.getvalue().strip()
        if warn:
            self.notes.append(f"runtime said: {warn.splitlines()[0]}")

    def _state(self, values: dict[str, float]) -> State:
        ctx = self._ctx
        for pid, v in values.items():
            ctx.setParamFloat(self._param_index[pid], v)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                ctx.update()
        except Exception as e:  # a corrupt moc that loaded can still break the runtime anywhere
            raise SourceError(f"{self._moc_path}: truncated or corrupt moc (the runtime failed: "
                              f"{first_line(e)})") from None
        n = len(ctx.drawDataList)
        verts: list[np.ndarray | None] = []
        opacity = np.zeros(n)
        order = np.zeros(n)
        visible = np.zeros(n, bool)
        for i, dc in enumerate(ctx.drawContextList):
            ok = dc.isAvailable()
            visible[i] = ok
            if ok:
                verts.append(np.asarray(dc.getTransformedPoints(), np.float64).reshape(-1, 2).copy())
                part_op = ctx.partsContextList[dc.partsIndex].getPartsOpacity()
                opacity[i] = float(dc.interpolatedOpacity) * float(part_op) * float(dc.baseOpacity)
                order[i] = float(np.floor(dc.interpolatedDrawOrder))
            else:
                verts.append(None)
                order[i] = float(np.floor(dc.interpolatedDrawOrder or 0))
        return State(verts, np.clip(opacity, 0.0, 1.0), order, visible)
