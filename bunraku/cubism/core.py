"""A ctypes binding to the official Live2D Cubism Core.

The Core is not a separate library here: ``live2d-py`` links it statically into its
extension module ``live2d/_live2d.so`` and exports the whole C API (``csm*``), so we load
that file with ctypes (without importing the ``live2d`` package, which prints a banner
and pulls in OpenGL). Nothing of the Core's output is reinterpreted beyond frames:

* vertices: the Core gives model units, y up; we return canvas pixels, y down:
  ``x_px = x * ppu + origin_x``, ``y_px = origin_y - y * ppu``;
* UVs: the Core gives v up; we return image space, v down (``v_img = 1 - v``);
* indices: the Core's triangle list as it is, shape (M, 3).

The Core requires the moc buffer 64-byte aligned and the model buffer 16-byte aligned;
both are kept alive by the :class:`CubismModel`. The Core does not apply ``pose3.json``.
"""

from __future__ import annotations

import ctypes as C
import importlib.util
import os
import sys
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

# csmConstantFlags / csmDynamicFlags bits (Live2DCubismCore.h).
BLEND_ADDITIVE = 1 << 0
BLEND_MULTIPLICATIVE = 1 << 1
IS_DOUBLE_SIDED = 1 << 2
IS_INVERTED_MASK = 1 << 3
IS_VISIBLE = 1 << 0


class CoreError(RuntimeError):
    """The Core refused a moc (inconsistent, unsupported version) or is unavailable."""


class _Vec2(C.Structure):
    _fields_ = [("x", C.c_float), ("y", C.c_float)]


def core_library_path() -> Path:
    """Path of live2d-py's extension module that carries the Cubism Core."""
    spec = importlib.util.find_spec("live2d")
    if spec is None or not spec.submodule_search_locations:
        raise CoreError("live2d-py is not installed: the Cubism Core comes from it")
    for folder in spec.submodule_search_locations:
        hits = sorted(Path(folder).glob("_live2d*.so"))
        if hits:
            return hits[0]
    raise CoreError("live2d-py is installed but its extension module _live2d*.so is missing")


_P = C.c_void_p
_SIGS: dict[str, tuple] = {
    "csmGetVersion": (C.c_uint, []),
    "csmGetLatestMocVersion": (C.c_uint, []),
    "csmGetMocVersion": (C.c_uint, [_P, C.c_uint]),
    "csmHasMocConsistency": (C.c_int, [_P, C.c_uint]),
    "csmReviveMocInPlace": (_P, [_P, C.c_uint]),
    "csmGetSizeofModel": (C.c_uint, [_P]),
    "csmInitializeModelInPlace": (_P, [_P, _P, C.c_uint]),
    "csmUpdateModel": (None, [_P]),
    "csmReadCanvasInfo": (None, [_P, C.POINTER(_Vec2), C.POINTER(_Vec2), C.POINTER(C.c_float)]),
    "csmGetParameterCount": (C.c_int, [_P]),
    "csmGetParameterIds": (C.POINTER(C.c_char_p), [_P]),
    "csmGetParameterMinimumValues": (C.POINTER(C.c_float), [_P]),
    "csmGetParameterMaximumValues": (C.POINTER(C.c_float), [_P]),
    "csmGetParameterDefaultValues": (C.POINTER(C.c_float), [_P]),
    "csmGetParameterValues": (C.POINTER(C.c_float), [_P]),
    "csmGetParameterKeyCounts": (C.POINTER(C.c_int), [_P]),
    "csmGetParameterKeyValues": (C.POINTER(C.POINTER(C.c_float)), [_P]),
    "csmGetPartCount": (C.c_int, [_P]),
    "csmGetPartIds": (C.POINTER(C.c_char_p), [_P]),
    "csmGetPartOpacities": (C.POINTER(C.c_float), [_P]),
    "csmGetPartParentPartIndices": (C.POINTER(C.c_int), [_P]),
    "csmGetDrawableCount": (C.c_int, [_P]),
    "csmGetDrawableIds": (C.POINTER(C.c_char_p), [_P]),
    "csmGetDrawableConstantFlags": (C.POINTER(C.c_ubyte), [_P]),
    "csmGetDrawableDynamicFlags": (C.POINTER(C.c_ubyte), [_P]),
    "csmGetDrawableBlendModes": (C.POINTER(C.c_int), [_P]),
    "csmGetDrawableTextureIndices": (C.POINTER(C.c_int), [_P]),
    "csmGetDrawableDrawOrders": (C.POINTER(C.c_int), [_P]),
    "csmGetRenderOrders": (C.POINTER(C.c_int), [_P]),
    "csmGetDrawableOpacities": (C.POINTER(C.c_float), [_P]),
    "csmGetDrawableMaskCounts": (C.POINTER(C.c_int), [_P]),
    "csmGetDrawableMasks": (C.POINTER(C.POINTER(C.c_int)), [_P]),
    "csmGetDrawableVertexCounts": (C.POINTER(C.c_int), [_P]),
    "csmGetDrawableVertexPositions": (C.POINTER(C.POINTER(_Vec2)), [_P]),
    "csmGetDrawableVertexUvs": (C.POINTER(C.POINTER(_Vec2)), [_P]),
    "csmGetDrawableIndexCounts": (C.POINTER(C.c_int), [_P]),
    "csmGetDrawableIndices": (C.POINTER(C.POINTER(C.c_ushort)), [_P]),
    "csmGetDrawableParentPartIndices": (C.POINTER(C.c_int), [_P]),
    "csmResetDrawableDynamicFlags": (None, [_P]),
    "csmSetLogFunction": (None, [_P]),
}

# The Core prints through its log function (a banner on every revive, errors on bad
# mocs); keep the messages for error reports instead of letting them reach stdout.
LOG: list[str] = []
_LOG_FN = C.CFUNCTYPE(None, C.c_char_p)(
    lambda msg: LOG.append(msg.decode("utf-8", "replace").strip())
)


@lru_cache(maxsize=1)
def _lib() -> C.CDLL:
    path = core_library_path()
    try:
        lib = C.CDLL(str(path))
    except OSError as e:
        raise CoreError(f"{path}: cannot load the Cubism Core ({e})") from None
    for name, (res, args) in _SIGS.items():
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args
    lib.csmSetLogFunction(C.cast(_LOG_FN, C.c_void_p))
    return lib


def core_version() -> str:
    """The Core's version as ``major.minor.patch``."""
    v = _lib().csmGetVersion()
    return f"{v >> 24}.{(v >> 16) & 0xFF}.{v & 0xFFFF}"


def latest_moc_version() -> int:
    return int(_lib().csmGetLatestMocVersion())


@contextmanager
def _quiet_stdout():
    """Silence fd 1 (C stdio included): reviving a moc prints a version banner with
    printf, outside the Core's log function."""
    sys.stdout.flush()
    libc = C.CDLL(None)
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _aligned(nbytes: int, alignment: int) -> tuple[C.Array, int]:
    """A zeroed ctypes buffer and the first address in it that is ``alignment``-aligned."""
    buf = (C.c_ubyte * (nbytes + alignment))()
    addr = C.addressof(buf)
    return buf, addr + (-addr) % alignment


@dataclass
class CanvasInfo:
    """size and origin in canvas pixels; pixels_per_unit converts model units to pixels."""

    size: tuple[float, float]
    origin: tuple[float, float]
    pixels_per_unit: float


@dataclass
class Drawable:
    """One art mesh as the Core outputs it after the last ``update()``.

    vertices: (N, 2) float64 canvas pixels, x right, y down.
    uvs: (N, 2) float64 image space, u right, v down, (0, 0) = top-left of the texture.
    indices: (M, 3) int32 triangles into vertices, the Core's order.
    render_order: this drawable's rank in drawing (lower = drawn earlier, further back);
        with moc3 version 6 the ranks also count offscreen targets, so they can skip.
    masks: indices of the drawables that clip this one.
    blend_mode: 0 normal, 1 additive, 2 multiplicative (from the constant flags, which
        is what moc3 versions 1-5 use).
    blend_mode_raw: the Core's ``csmGetDrawableBlendModes`` value, which carries the
        Cubism 5.3 (moc3 version 6) colour/alpha blend types.
    """

    index: int
    id: str
    vertices: np.ndarray
    uvs: np.ndarray
    indices: np.ndarray
    texture_index: int
    draw_order: int
    render_order: int
    opacity: float
    parent_part_index: int
    constant_flags: int
    dynamic_flags: int
    masks: list[int]
    blend_mode: int
    blend_mode_raw: int

    @property
    def visible(self) -> bool:
        return bool(self.dynamic_flags & IS_VISIBLE)

    @property
    def double_sided(self) -> bool:
        return bool(self.constant_flags & IS_DOUBLE_SIDED)

    @property
    def inverted_mask(self) -> bool:
        return bool(self.constant_flags & IS_INVERTED_MASK)


def _ids(ptr, n: int) -> list[str]:
    try:
        return [ptr[i].decode("utf-8") for i in range(n)]
    except UnicodeDecodeError:  # a corrupt moc the consistency check let through
        raise CoreError("an id in the moc is not UTF-8 text") from None


def _floats(ptr, n: int) -> np.ndarray:
    return np.ctypeslib.as_array(ptr, (n,)).astype(np.float64) if n else np.zeros(0)


def _ints(ptr, n: int) -> np.ndarray:
    return np.ctypeslib.as_array(ptr, (n,)).astype(np.int64) if n else np.zeros(0, np.int64)


class CubismModel:
    """A moc3 revived in the official Core, with one model instance.

    Parameter values persist between calls; ``set_parameters`` then ``update`` recomputes
    everything; ``drawables()`` reads the result.
    """

    def __init__(self, data: bytes):
        lib = _lib()
        data = bytes(data)
        if len(data) < 64 or data[:4] != b"MOC3":
            raise CoreError("not a .moc3 file (no MOC3 magic)")
        self._moc_buf, moc_addr = _aligned(len(data), 64)
        C.memmove(moc_addr, data, len(data))
        self.moc_version = int(lib.csmGetMocVersion(moc_addr, len(data)))
        self.consistent = bool(lib.csmHasMocConsistency(moc_addr, len(data)))
        if not self.consistent:
            raise CoreError(f"the Core's consistency check rejects this moc3 (version byte {data[4]})")
        if self.moc_version > latest_moc_version():
            raise CoreError(
                f"moc3 version {self.moc_version} is newer than the Core's {latest_moc_version()}"
            )
        # ReviveMocInPlace uses the buffer; it must outlive the model.
        with _quiet_stdout():
            self._moc = lib.csmReviveMocInPlace(moc_addr, len(data))
        if not self._moc:
            raise CoreError("the Core could not revive this moc3")
        size = int(lib.csmGetSizeofModel(self._moc))
        self._model_buf, model_addr = _aligned(size, 16)
        self._model = lib.csmInitializeModelInPlace(self._moc, model_addr, size)
        if not self._model:
            raise CoreError("the Core could not initialise a model from this moc3")
        m = self._model
        self._lib = lib
        sz, org, ppu = _Vec2(), _Vec2(), C.c_float()
        lib.csmReadCanvasInfo(m, C.byref(sz), C.byref(org), C.byref(ppu))
        self.canvas_info = CanvasInfo((sz.x, sz.y), (org.x, org.y), float(ppu.value))

        n = int(lib.csmGetParameterCount(m))
        self.parameter_ids = _ids(lib.csmGetParameterIds(m), n)
        self.parameter_min = _floats(lib.csmGetParameterMinimumValues(m), n)
        self.parameter_max = _floats(lib.csmGetParameterMaximumValues(m), n)
        self.parameter_default = _floats(lib.csmGetParameterDefaultValues(m), n)
        counts = _ints(lib.csmGetParameterKeyCounts(m), n)
        kv = lib.csmGetParameterKeyValues(m)
        self.parameter_keys = [_floats(kv[i], int(counts[i])) for i in range(n)]
        self._values = np.ctypeslib.as_array(lib.csmGetParameterValues(m), (n,)) if n else None
        self._param_index = {p: i for i, p in enumerate(self.parameter_ids)}

        np_ = int(lib.csmGetPartCount(m))
        self.part_ids = _ids(lib.csmGetPartIds(m), np_)
        self.part_parent_indices = _ints(lib.csmGetPartParentPartIndices(m), np_)
        self._part_opacities = (
            np.ctypeslib.as_array(lib.csmGetPartOpacities(m), (np_,)) if np_ else None
        )
        nd = int(lib.csmGetDrawableCount(m))
        self.drawable_count = nd
        self.drawable_ids = _ids(lib.csmGetDrawableIds(m), nd)
        self.update()

    @classmethod
    def from_moc3_bytes(cls, data: bytes) -> CubismModel:
        return cls(data)

    @classmethod
    def from_file(cls, path: str | Path) -> CubismModel:
        return cls(Path(path).read_bytes())

    # -- parameters and parts ------------------------------------------------------------

    @property
    def parameter_values(self) -> np.ndarray:
        """Current values (a copy), in ``parameter_ids`` order."""
        return np.array(self._values, np.float64) if self._values is not None else np.zeros(0)

    def set_parameters(self, values: Mapping[str, float]) -> None:
        """Set {parameter id: value}; unknown ids raise KeyError. Call ``update()`` next."""
        for pid, v in values.items():
            self._values[self._param_index[pid]] = float(v)

    def reset_parameters(self) -> None:
        """All parameters back to their defaults."""
        if self._values is not None:
            self._values[:] = self.parameter_default.astype(np.float32)

    @property
    def part_opacities(self) -> np.ndarray:
        return (
            np.array(self._part_opacities, np.float64)
            if self._part_opacities is not None
            else np.zeros(0)
        )

    def set_part_opacities(self, values: Mapping[str | int, float]) -> None:
        """Set part opacities by part id or index (e.g. to emulate a pose3 reset)."""
        for k, v in values.items():
            i = k if isinstance(k, int) else self.part_ids.index(k)
            self._part_opacities[i] = float(v)

    def update(self) -> None:
        """Recompute the model at the current parameter values and part opacities."""
        self._lib.csmResetDrawableDynamicFlags(self._model)
        self._lib.csmUpdateModel(self._model)

    # -- drawables -----------------------------------------------------------------------

    def drawables(self) -> list[Drawable]:
        """Every art mesh at the state of the last ``update()`` (see :class:`Drawable`)."""
        lib, m, nd = self._lib, self._model, self.drawable_count
        if nd == 0:
            return []
        ci = self.canvas_info
        ppu, (ox, oy) = ci.pixels_per_unit, ci.origin
        cflags = _ints(lib.csmGetDrawableConstantFlags(m), nd)
        dflags = _ints(lib.csmGetDrawableDynamicFlags(m), nd)
        blend_raw = _ints(lib.csmGetDrawableBlendModes(m), nd)
        tex = _ints(lib.csmGetDrawableTextureIndices(m), nd)
        dord = _ints(lib.csmGetDrawableDrawOrders(m), nd)
        rord = _ints(lib.csmGetRenderOrders(m), nd)
        opac = _floats(lib.csmGetDrawableOpacities(m), nd)
        mcount = _ints(lib.csmGetDrawableMaskCounts(m), nd)
        masks = lib.csmGetDrawableMasks(m)
        vcount = _ints(lib.csmGetDrawableVertexCounts(m), nd)
        pos = lib.csmGetDrawableVertexPositions(m)
        uv = lib.csmGetDrawableVertexUvs(m)
        icount = _ints(lib.csmGetDrawableIndexCounts(m), nd)
        idx = lib.csmGetDrawableIndices(m)
        parent = _ints(lib.csmGetDrawableParentPartIndices(m), nd)
        out = []
        for i in range(nd):
            nv, ni = int(vcount[i]), int(icount[i])
            if nv:
                p = np.ctypeslib.as_array(C.cast(pos[i], C.POINTER(C.c_float)), (nv, 2))
                t = np.ctypeslib.as_array(C.cast(uv[i], C.POINTER(C.c_float)), (nv, 2))
                verts = np.empty((nv, 2))
                verts[:, 0] = p[:, 0].astype(np.float64) * ppu + ox
                verts[:, 1] = oy - p[:, 1].astype(np.float64) * ppu
                uvs = np.empty((nv, 2))
                uvs[:, 0] = t[:, 0]
                uvs[:, 1] = 1.0 - t[:, 1].astype(np.float64)
            else:
                verts = np.zeros((0, 2))
                uvs = np.zeros((0, 2))
            if ni % 3:  # a corrupt moc the consistency check let through
                raise CoreError(f"drawable {self.drawable_ids[i]!r} has {ni} triangle indices, not a multiple of 3")
            tris = (
                np.ctypeslib.as_array(idx[i], (ni,)).astype(np.int32).reshape(-1, 3)
                if ni
                else np.zeros((0, 3), np.int32)
            )
            nm = int(mcount[i])
            mk = [int(masks[i][j]) for j in range(nm)]
            cf = int(cflags[i])
            blend = 1 if cf & BLEND_ADDITIVE else 2 if cf & BLEND_MULTIPLICATIVE else 0
            out.append(
                Drawable(
                    index=i,
                    id=self.drawable_ids[i],
                    vertices=verts,
                    uvs=uvs,
                    indices=tris,
                    texture_index=int(tex[i]),
                    draw_order=int(dord[i]),
                    render_order=int(rord[i]),
                    opacity=float(opac[i]),
                    parent_part_index=int(parent[i]),
                    constant_flags=cf,
                    dynamic_flags=int(dflags[i]),
                    masks=mk,
                    blend_mode=blend,
                    blend_mode_raw=int(blend_raw[i]),
                )
            )
        return out

    def vertices_px(self) -> list[np.ndarray]:
        """Just the vertices of every drawable, canvas pixels y down (cheaper than drawables())."""
        lib, m, nd = self._lib, self._model, self.drawable_count
        ci = self.canvas_info
        ppu, (ox, oy) = ci.pixels_per_unit, ci.origin
        vcount = _ints(lib.csmGetDrawableVertexCounts(m), nd)
        pos = lib.csmGetDrawableVertexPositions(m)
        out = []
        for i in range(nd):
            nv = int(vcount[i])
            if not nv:
                out.append(np.zeros((0, 2)))
                continue
            p = np.ctypeslib.as_array(C.cast(pos[i], C.POINTER(C.c_float)), (nv, 2))
            v = p.astype(np.float64)
            v[:, 0] = v[:, 0] * ppu + ox
            v[:, 1] = oy - v[:, 1] * ppu
            out.append(v)
        return out
