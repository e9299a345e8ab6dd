"""The offline renderer: moderngl on a headless EGL context (Mesa llvmpipe on a CPU).

Each layer is a textured triangle mesh; textures are premultiplied 8-bit with our own mip
chain (``textures.mip_chain``, the same one the NumPy reference samples), minified
trilinearly, drawn back to front with each layer's blend (normal is "over": ONE,
ONE_MINUS_SRC_ALPHA) into an 8-bit framebuffer at 2x the output size (as the WebGL viewer
does), then box-filtered down on the GPU into a float target (paper App. "Rendering").

A clipped layer (``Layer.masks``) is drawn after its mask layers have been drawn "over"
(at full opacity, whatever their own) into a mask target of the framebuffer's size, whose
alpha is then their union; the layer's fragments are scaled by it (or by 1 - it when
inverted), as Cubism's clipping does.
"""

from __future__ import annotations

import os
from functools import lru_cache
from importlib import resources

import moderngl
import numpy as np

from bunraku.errors import UserError
from bunraku.render.textures import mip_chain, premultiply, quantize8
from bunraku.rig.model import Rig
from bunraku.rig.pose import Pose, Poser

SUPERSAMPLE = 2
MAX_SIDE = 8192


def shader_source(name: str) -> str:
    """A shared GLSL body (``layer.vert`` / ``layer.frag``) without its #version line."""
    return resources.files("bunraku.render").joinpath("glsl", name).read_text()


@lru_cache(maxsize=1)
def _context() -> moderngl.Context:
    # llvmpipe's own thread count guess ran 1.6x slower here than one thread per usable
    # core (benchmarks/bench_render.py); a user's explicit setting wins
    os.environ.setdefault("LP_NUM_THREADS", str(len(os.sched_getaffinity(0))))
    try:
        return moderngl.create_context(standalone=True, backend="egl", require=330)
    except Exception as e:  # no EGL / no Mesa: a setup problem, not a bug
        raise UserError(
            f"offline renderer: cannot create a headless EGL OpenGL 3.3 context ({e}); "
            "install Mesa's EGL (make bootstrap does: libegl1 libegl-mesa0 libgl1-mesa-dri)"
        ) from None


_RESOLVE_VS = """#version 330
out vec2 v_px;
void main() {
    vec2 p = vec2(float((gl_VertexID & 1) * 4 - 1), float((gl_VertexID & 2) * 2 - 1));
    gl_Position = vec4(p, 0.0, 1.0);
}
"""

# The supersampling resolve: an exact 2x2 box average of the supersampled framebuffer.
# u_straight = 0 keeps it premultiplied (float target); 1 optionally puts it over the
# opaque colour u_bg (when u_bg.a > 0) and un-premultiplies for an 8-bit target, zeroing
# the colour of pixels whose alpha rounds to 0 (as textures.to_straight_uint8 does).
_RESOLVE_FS = """#version 330
uniform sampler2D u_src;
uniform int u_straight;
uniform vec4 u_bg;
out vec4 o_color;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy) * 2;
    vec4 c = 0.25 * (texelFetch(u_src, p, 0) + texelFetch(u_src, p + ivec2(1, 0), 0)
                     + texelFetch(u_src, p + ivec2(0, 1), 0) + texelFetch(u_src, p + ivec2(1, 1), 0));
    if (u_straight == 0) {
        o_color = c;
        return;
    }
    if (u_bg.a > 0.0) {
        c = vec4(c.rgb + (1.0 - c.a) * u_bg.rgb, 1.0);
    }
    float a8 = floor(clamp(c.a, 0.0, 1.0) * 255.0 + 0.5);
    o_color = a8 > 0.0 ? vec4(clamp(c.rgb / c.a, 0.0, 1.0), a8 / 255.0) : vec4(0.0);
}
"""


@lru_cache(maxsize=1)
def _resolve_program() -> moderngl.Program:
    return _context().program(vertex_shader=_RESOLVE_VS, fragment_shader=_RESOLVE_FS)


@lru_cache(maxsize=1)
def _program() -> moderngl.Program:
    ctx = _context()
    return ctx.program(
        vertex_shader="#version 330\n" + shader_source("layer.vert"),
        fragment_shader="#version 330\n" + shader_source("layer.frag"),
    )


def check_render_size(size: int | None) -> None:
    """Raise UserError unless ``size`` (``--size``: the longest side) is None or 1..MAX_SIDE."""
    if size is not None and not 1 <= size <= MAX_SIDE:
        raise UserError(f"--size {size}: must be between 1 and {MAX_SIDE}")


def output_size(rig: Rig, size: int | None) -> tuple[int, int]:
    """(width, height) in pixels of a render whose longest side is ``size`` (canvas if None),
    each between 1 and ``MAX_SIDE``: UserError for a ``size`` out of range or a canvas
    larger than that without one. The canvas is a validated one (integer sides, see
    ``rig.model.check_canvas``)."""
    w, h = int(rig.canvas.width), int(rig.canvas.height)
    if size is None:
        if max(w, h) > MAX_SIDE:
            raise UserError(
                f"canvas {w}x{h}: larger than the renderer's {MAX_SIDE} px a side; "
                f"pass --size N (at most {MAX_SIDE}) for a smaller render"
            )
        return w, h
    check_render_size(size)
    s = size / max(w, h)
    return max(1, round(w * s)), max(1, round(h * s))


#: The Cubism blend equations on premultiplied colour (``bunraku.rig.model.Layer.blend``)
#: as (source rgb, destination rgb, source alpha, destination alpha) factors.
_BLEND_FUNCS = {
    "normal": (moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA),
    "additive": (moderngl.ONE, moderngl.ONE, moderngl.ZERO, moderngl.ONE),
    "multiply": (moderngl.DST_COLOR, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ZERO, moderngl.ONE),
}


class Renderer:
    """A rig prepared for drawing many frames (textures and index buffers uploaded once)."""

    def __init__(self, rig: Rig, size: int | None = None):
        self.rig = rig
        self.poser = Poser(rig)
        self.width, self.height = output_size(rig, size)
        ctx = _context()
        prog = _program()
        self._fw, self._fh = self.width * SUPERSAMPLE, self.height * SUPERSAMPLE
        with ctx:
            self._ss_tex = ctx.texture((self._fw, self._fh), 4, dtype="f1")
            self._ss_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._fbo = ctx.framebuffer(color_attachments=[self._ss_tex])
            self._masks = rig.mask_indices()
            self._mask_tex = self._mask_fbo = self._no_mask = None
            if any(self._masks):
                self._mask_tex = ctx.texture((self._fw, self._fh), 4, dtype="f1")
                self._mask_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
                self._mask_fbo = ctx.framebuffer(color_attachments=[self._mask_tex])
                # bound to the mask's unit while the mask itself is drawn into: a texture
                # that is both sampled and the target is a feedback loop (undefined in GL)
                self._no_mask = ctx.texture((1, 1), 4, dtype="f1")
            self._out = ctx.framebuffer(color_attachments=[ctx.renderbuffer((self.width, self.height), 4, dtype="f4")])
            self._out8 = ctx.framebuffer(color_attachments=[ctx.renderbuffer((self.width, self.height), 4, dtype="f1")])
            self._resolve_vao = ctx.vertex_array(_resolve_program(), [])
            # one position buffer for every layer, written once a frame; indices are
            # pre-offset into it, so each layer is one indexed draw of its own range
            starts = rig.vertex_starts()
            self._pos = ctx.buffer(reserve=max(int(starts[-1]), 1) * 8)
            # GL buffers cannot be empty: a rig with no vertices or no triangles gets one
            # placeholder entry, never drawn (layers without triangles are skipped)
            uvs = np.concatenate([l.mesh.uvs for l in rig.layers] + [np.zeros((0, 2))]).astype("f4")
            self._uv = ctx.buffer((uvs if uvs.size else np.zeros((1, 2), "f4")).tobytes())
            idx = [l.mesh.triangles.astype(np.int64) + starts[i] for i, l in enumerate(rig.layers)]
            tris = np.concatenate(idx + [np.zeros((0, 3), np.int64)]).astype("u4")
            self._ibo = ctx.buffer((tris if tris.size else np.zeros((1, 3), "u4")).tobytes())
            self._vao = ctx.vertex_array(prog, [(self._pos, "2f", "a_pos"), (self._uv, "2f", "a_uv")],
                                         self._ibo, index_element_size=4)
            self._layers = []
            first = 0
            for layer in rig.layers:
                m = layer.mesh
                n_idx = 3 * m.triangle_count
                if m.triangle_count == 0:
                    self._layers.append(None)
                    continue
                levels = mip_chain(premultiply(layer.texture))
                tex = ctx.texture((levels[0].shape[1], levels[0].shape[0]), 4, dtype="f1")
                tex.build_mipmaps()  # allocates every level; we then write our own chain
                for i, lv in enumerate(levels):
                    tex.write(quantize8(lv).tobytes(), level=i)
                tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
                tex.repeat_x = tex.repeat_y = False
                self._layers.append((tex, first, n_idx))
                first += n_idx

    def render_premultiplied(self, values: dict[str, float] | None = None) -> np.ndarray:
        """(H, W, 4) float32 premultiplied RGBA in [0, 1]."""
        return self._draw(self.poser(values), None, straight=False)

    def _draw(self, p: Pose, background, straight: bool) -> np.ndarray:
        ctx = _context()
        prog = _program()
        with ctx:
            self._fbo.use()
            ctx.viewport = (0, 0, self._fw, self._fh)
            self._fbo.clear(0.0, 0.0, 0.0, 0.0)
            ctx.enable(moderngl.BLEND)
            ctx.disable(moderngl.CULL_FACE | moderngl.DEPTH_TEST)
            ctx.blend_func = moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA
            prog["u_canvas"].value = (float(self.rig.canvas.width), float(self.rig.canvas.height))
            prog["u_view"].value = (1.0, 0.0, 0.0)
            prog["u_tex"].value = 0
            prog["u_mask"].value = 1
            prog["u_mask_mode"].value = 0
            if p.vertices:
                self._pos.write(np.concatenate(p.vertices).astype("f4").tobytes())
            drawn_mask = None
            for i in p.order:
                entry = self._layers[i]
                if entry is None or p.opacity[i] <= 0.0:
                    continue
                tex, first, n_idx = entry
                layer = self.rig.layers[i]
                if self._masks[i]:
                    if drawn_mask != self._masks[i]:
                        self._draw_mask(self._masks[i])
                        drawn_mask = self._masks[i]
                    self._mask_tex.use(1)
                    prog["u_mask_mode"].value = 2 if layer.mask_inverted else 1
                ctx.blend_func = _BLEND_FUNCS[layer.blend]
                tex.use(0)
                prog["u_opacity"].value = float(p.opacity[i])
                self._vao.render(moderngl.TRIANGLES, vertices=n_idx, first=first)
                prog["u_mask_mode"].value = 0
            target = self._out8 if straight else self._out
            target.use()
            ctx.viewport = (0, 0, self.width, self.height)
            ctx.disable(moderngl.BLEND)
            self._ss_tex.use(0)
            res = _resolve_program()
            res["u_src"].value = 0
            res["u_straight"].value = int(straight)
            bg = (0.0, 0.0, 0.0, 0.0) if background is None else tuple(c / 255.0 for c in background) + (1.0,)
            res["u_bg"].value = bg
            self._resolve_vao.render(moderngl.TRIANGLES, vertices=3)
            if straight:
                raw = target.read(components=4, dtype="f1")
                return np.frombuffer(raw, np.uint8).reshape(self.height, self.width, 4)[::-1].copy()
            raw = target.read(components=4, dtype="f4")
        return np.frombuffer(raw, np.float32).reshape(self.height, self.width, 4)[::-1].copy()

    def _draw_mask(self, mask: tuple[int, ...]) -> None:
        """Draw the union of the layers ``mask`` (indices) into the mask target's alpha,
        then make the main framebuffer current again (blend left as "over")."""
        ctx, prog = _context(), _program()
        self._no_mask.use(1)
        self._mask_fbo.use()
        self._mask_fbo.clear(0.0, 0.0, 0.0, 0.0)
        ctx.blend_func = _BLEND_FUNCS["normal"]
        prog["u_opacity"].value = 1.0
        for m in mask:
            entry = self._layers[m]
            if entry is not None:
                entry[0].use(0)
                self._vao.render(moderngl.TRIANGLES, vertices=entry[2], first=entry[1])
        self._fbo.use()

    def render(self, values: dict[str, float] | None = None, background: tuple[int, int, int] | None = None) -> np.ndarray:
        """(H, W, 4) uint8 straight-alpha RGBA (opaque when ``background`` is given)."""
        return self._draw(self.poser(values), background, straight=True)

    def render_pose(self, pose: Pose, background: tuple[int, int, int] | None = None) -> np.ndarray:
        """Draw a given ``Pose`` of this rig (per-layer vertices in the shared frame, as
        ``Poser`` makes them; opacity; back-to-front order) instead of posing it from
        parameter values: how a displacement field that no track holds is seen.
        (H, W, 4) uint8 straight-alpha RGBA."""
        if [len(v) for v in pose.vertices] != [l.mesh.vertex_count for l in self.rig.layers]:
            raise ValueError("render_pose: the pose's vertex counts are not the rig's")
        return self._draw(pose, background, straight=True)

    def release(self) -> None:
        with _context():
            for entry in self._layers:
                if entry is not None:
                    entry[0].release()
            for obj in (self._vao, self._pos, self._uv, self._ibo):
                obj.release()
            for obj in (self._fbo, self._out, self._out8, self._ss_tex, self._resolve_vao,
                        self._mask_fbo, self._mask_tex, self._no_mask):
                if obj is not None:
                    obj.release()
        self._layers = []


def render(rig: Rig, values: dict[str, float] | None = None, size: int | None = None,
           background: tuple[int, int, int] | None = None) -> np.ndarray:
    """Render one pose of ``rig``: (H, W, 4) uint8 straight-alpha RGBA."""
    r = Renderer(rig, size)
    try:
        return r.render(values, background)
    finally:
        r.release()
