// The Bunraku viewer page: loads the bundle the server was started with, draws it with the
// offline renderer's GLSL (premultiplied alpha, trilinear mipmaps, anisotropic filtering,
// 2x supersampled backing store) and wires the controls. Frames: vertices are in the
// shared [-1,1] frame (y down); layer.vert maps them to the canvas.

import { BundleError, loadBundle } from "./bundle.js";
import { Poser } from "./pose.js";

const SUPERSAMPLE = 2; // backing-store pixels per output pixel, per axis (paper App. "Rendering")
const MAX_BACKING = 4096; // longest side of any framebuffer we draw into
const ANISOTROPY = 8; // the paper's setting; more only costs bandwidth on sheared meshes
const BUNDLE = "bundle/";
const MESH_COLOR = [0.25, 0.85, 1.0, 0.55]; // straight RGBA; premultiplied at use
const ARROW_COLOR = [1.0, 0.3, 0.55, 0.95];
const MAX_ARROWS = 500; // more arrows overlap into a smear; vertices beyond are strided
const ARROW_WIDTH = 1.5; // CSS px
const STATS_WINDOW = 60; // frames in the read-out's medians

const $ = (id) => document.getElementById(id);

const FLAT_FRAG = `precision highp float;
uniform vec4 u_color;  // premultiplied
out vec4 o_color;
void main() { o_color = u_color; }
`;

function premul([r, g, b, a]) {
  return [r * a, g * a, b * a, a];
}

function median(xs) {
  if (!xs.length) return NaN;
  const s = [...xs].sort((a, b) => a - b);
  return s[s.length >> 1];
}

function showError(err) {
  console.error(err);
  document.body.dataset.state = "error";
  $("error-message").textContent = err instanceof BundleError ? err.message : `${err.name || "Error"}: ${err.message || err}`;
  $("error").hidden = false;
  $("view").hidden = true;
}

async function fetchShader(name) {
  const file = `glsl/${name}`;
  let res;
  try {
    res = await fetch(file, { cache: "no-store" });
  } catch (e) {
    throw new BundleError(file, `could not be fetched (${e.message})`);
  }
  if (!res.ok) throw new BundleError(file, `the server answered ${res.status} ${res.statusText}`);
  return res.text();
}

function compile(gl, type, source, name) {
  const s = gl.createShader(type);
  gl.shaderSource(s, source);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) {
    throw new BundleError(name, `shader does not compile: ${gl.getShaderInfoLog(s)}`);
  }
  return s;
}

// Both programs share layer.vert; fixed attribute locations let one VAO feed either.
function program(gl, vert, frag, names) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, "#version 300 es\n" + vert, names[0]));
  gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, "#version 300 es\n" + frag, names[1]));
  gl.bindAttribLocation(p, 0, "a_pos");
  gl.bindAttribLocation(p, 1, "a_uv");
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) {
    throw new BundleError(names.join(" + "), `program does not link: ${gl.getProgramInfoLog(p)}`);
  }
  const u = {};
  const n = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS);
  for (let i = 0; i < n; i++) {
    const name = gl.getActiveUniform(p, i).name;
    u[name] = gl.getUniformLocation(p, name);
  }
  return { p, u };
}

// Unique undirected edges of a triangle list, as pairs of (offset) vertex indices.
function edgesOf(triangles, nv, start) {
  const seen = new Set();
  const out = [];
  for (let t = 0; t < triangles.length; t += 3) {
    for (const [a, b] of [[0, 1], [1, 2], [2, 0]]) {
      const i = triangles[t + a];
      const j = triangles[t + b];
      const key = Math.min(i, j) * nv + Math.max(i, j);
      if (!seen.has(key)) {
        seen.add(key);
        out.push(i + start, j + start);
      }
    }
  }
  return out;
}

// Output size (longest side ``longest`` px, aspect of the canvas) as the offline renderer
// computes it, then the supersampled framebuffer size, clamped to MAX_BACKING.
function frameSizes(canvas, longest, maxSide = MAX_BACKING) {
  const s = longest / Math.max(canvas.width, canvas.height);
  const out = [Math.max(1, Math.round(canvas.width * s)), Math.max(1, Math.round(canvas.height * s))];
  let back = out.map((v) => v * SUPERSAMPLE);
  const m = Math.max(...back);
  if (m > maxSide) back = back.map((v) => Math.max(1, Math.floor((v * maxSide) / m)));
  return { out, back };
}

class Renderer {
  constructor(gl, rig, images, vert, frag) {
    this.gl = gl;
    this.rig = rig;
    this.layerProg = program(gl, vert, frag, ["glsl/layer.vert", "glsl/layer.frag"]);
    this.flatProg = program(gl, vert, FLAT_FRAG, ["glsl/layer.vert", "overlay.frag"]);
    const L = rig.layers.length;
    this.starts = new Int32Array(L + 1);
    rig.layers.forEach((l, i) => (this.starts[i + 1] = this.starts[i] + l.vertices.length / 2));
    const nv = this.starts[L];
    this.positions = new Float32Array(2 * nv);
    const uvs = new Float32Array(2 * nv);
    rig.layers.forEach((l, i) => uvs.set(l.uvs, 2 * this.starts[i]));
    // One vertex buffer for every layer; per-layer index ranges carry the offsets.
    const tri = [];
    const edge = [];
    this.triRange = [];
    this.edgeRange = [];
    rig.layers.forEach((l, i) => {
      const s = this.starts[i];
      this.triRange.push([tri.length, l.triangles.length]);
      for (const v of l.triangles) tri.push(v + s);
      const e = edgesOf(l.triangles, l.vertices.length / 2, s);
      this.edgeRange.push([edge.length, e.length]);
      for (const v of e) edge.push(v);
    });
    this.posBuf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.posBuf);
    gl.bufferData(gl.ARRAY_BUFFER, this.positions.byteLength, gl.DYNAMIC_DRAW);
    const uvBuf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, uvBuf);
    gl.bufferData(gl.ARRAY_BUFFER, uvs, gl.STATIC_DRAW);
    const vao = (indices) => {
      const v = gl.createVertexArray();
      gl.bindVertexArray(v);
      gl.bindBuffer(gl.ARRAY_BUFFER, this.posBuf);
      gl.enableVertexAttribArray(0);
      gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, uvBuf);
      gl.enableVertexAttribArray(1);
      gl.vertexAttribPointer(1, 2, gl.FLOAT, false, 0, 0);
      const ibo = gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ibo);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(indices), gl.STATIC_DRAW);
      gl.bindVertexArray(null);
      return v;
    };
    this.triVao = vao(tri);
    this.edgeVao = vao(edge);
    this.arrowBuf = gl.createBuffer();
    this.arrowVao = gl.createVertexArray();
    gl.bindVertexArray(this.arrowVao);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.arrowBuf);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    gl.bindVertexArray(null);

    const aniso = gl.getExtension("EXT_texture_filter_anisotropic");
    this.anisotropy = aniso ? Math.min(ANISOTROPY, gl.getParameter(aniso.MAX_TEXTURE_MAX_ANISOTROPY_EXT)) : 1;
    this.textures = images.map((img) => {
      const tex = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, tex);
      // The ImageBitmap is already premultiplied (bundle.js); generateMipmap then averages
      // in premultiplied space, like the offline renderer's own chain.
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA8, gl.RGBA, gl.UNSIGNED_BYTE, img);
      gl.generateMipmap(gl.TEXTURE_2D);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR_MIPMAP_LINEAR);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
      if (aniso) gl.texParameterf(gl.TEXTURE_2D, aniso.TEXTURE_MAX_ANISOTROPY_EXT, this.anisotropy);
      img.close();
      return tex;
    });
    this.maxSide = Math.min(MAX_BACKING, gl.getParameter(gl.MAX_RENDERBUFFER_SIZE), ...gl.getParameter(gl.MAX_VIEWPORT_DIMS));
    // Clipping (Layer.masks): per layer, the indices of its mask layers and a key for them.
    const index = new Map(rig.layers.map((l, i) => [l.id, i]));
    this.masks = rig.layers.map((l) => l.masks.map((m) => index.get(m)));
    this.maskKeys = this.masks.map((m) => m.join(","));
    this.mask = null; // {tex, fb, w, h}: allocated at the size of the target drawn into
  }

  // The mask target, w x h like the framebuffer the layers go into (layer.frag reads it at
  // gl_FragCoord), allocated on first use and again when that size changes.
  maskTarget(w, h) {
    const gl = this.gl;
    if (this.mask && this.mask.w === w && this.mask.h === h) return this.mask;
    if (this.mask) {
      gl.deleteFramebuffer(this.mask.fb);
      gl.deleteTexture(this.mask.tex);
    }
    const tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.texStorage2D(gl.TEXTURE_2D, 1, gl.RGBA8, w, h);
    for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.NEAREST], [gl.TEXTURE_MAG_FILTER, gl.NEAREST],
      [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]]) gl.texParameteri(gl.TEXTURE_2D, k, v);
    const fb = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, tex, 0);
    this.mask = { tex, fb, w, h };
    return this.mask;
  }

  // Draws the union of layers ``mask`` (indices) "over", at full opacity whatever their own
  // opacity or visibility, into the mask target; then rebinds ``target`` (the framebuffer
  // being drawn into) as bunraku.render's _draw_mask does.
  drawMask(mask, w, h, target) {
    const gl = this.gl;
    const lp = this.layerProg;
    const m = this.maskTarget(w, h);
    // the mask texture must not be bound while it is the render target (a feedback loop)
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, null);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindFramebuffer(gl.FRAMEBUFFER, m.fb);
    gl.clearColor(0, 0, 0, 0);
    gl.clear(gl.COLOR_BUFFER_BIT);
    gl.blendFunc(gl.ONE, gl.ONE_MINUS_SRC_ALPHA);
    gl.uniform1f(lp.u.u_opacity, 1.0);
    gl.uniform1i(lp.u.u_mask_mode, 0);
    for (const j of mask) {
      const [first, count] = this.triRange[j];
      if (count === 0) continue;
      gl.bindTexture(gl.TEXTURE_2D, this.textures[j]);
      gl.drawElements(gl.TRIANGLES, count, gl.UNSIGNED_INT, 4 * first);
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, target);
  }

  // Draws ``pose`` into the bound framebuffer of size w x h. ``opts``: visible (bool per
  // layer), mesh (bool), arrows (Float32Array of triangle corners, frame units, or null).
  draw(pose, w, h, opts) {
    const gl = this.gl;
    gl.viewport(0, 0, w, h);
    gl.clearColor(0, 0, 0, 0);
    gl.clear(gl.COLOR_BUFFER_BIT);
    gl.disable(gl.DEPTH_TEST);
    gl.disable(gl.CULL_FACE);
    gl.enable(gl.BLEND);
    gl.blendFunc(gl.ONE, gl.ONE_MINUS_SRC_ALPHA);
    this.positions.set(pose.vertices);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.posBuf);
    gl.bufferSubData(gl.ARRAY_BUFFER, 0, this.positions);
    const cw = this.rig.canvas.width;
    const ch = this.rig.canvas.height;
    const lp = this.layerProg;
    gl.useProgram(lp.p);
    gl.uniform2f(lp.u.u_canvas, cw, ch);
    gl.uniform3f(lp.u.u_view, 1, 0, 0);
    gl.uniform1i(lp.u.u_tex, 0);
    gl.uniform1i(lp.u.u_mask, 1);
    gl.uniform1i(lp.u.u_mask_mode, 0);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindVertexArray(this.triVao);
    const target = gl.getParameter(gl.DRAW_FRAMEBUFFER_BINDING);
    let drawnMask = null; // the key of the masks now in the mask target
    for (const i of pose.order) {
      const [first, count] = this.triRange[i];
      if (!opts.visible[i] || pose.opacity[i] <= 0 || count === 0) continue;
      if (this.masks[i].length) {
        if (drawnMask !== this.maskKeys[i]) {
          this.drawMask(this.masks[i], w, h, target);
          drawnMask = this.maskKeys[i];
        }
        gl.activeTexture(gl.TEXTURE1);
        gl.bindTexture(gl.TEXTURE_2D, this.mask.tex);
        gl.activeTexture(gl.TEXTURE0);
        gl.uniform1i(lp.u.u_mask_mode, this.rig.layers[i].mask_inverted ? 2 : 1);
      } else {
        gl.uniform1i(lp.u.u_mask_mode, 0);
      }
      gl.uniform1f(lp.u.u_opacity, pose.opacity[i]);
      // the Cubism blend equations on premultiplied colour, as bunraku.render draws them
      const mode = this.rig.layers[i].blend;
      if (mode === "additive") gl.blendFuncSeparate(gl.ONE, gl.ONE, gl.ZERO, gl.ONE);
      else if (mode === "multiply") gl.blendFuncSeparate(gl.DST_COLOR, gl.ONE_MINUS_SRC_ALPHA, gl.ZERO, gl.ONE);
      else gl.blendFunc(gl.ONE, gl.ONE_MINUS_SRC_ALPHA);
      gl.bindTexture(gl.TEXTURE_2D, this.textures[i]);
      gl.drawElements(gl.TRIANGLES, count, gl.UNSIGNED_INT, 4 * first);
    }
    gl.uniform1i(lp.u.u_mask_mode, 0);
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, null);
    gl.activeTexture(gl.TEXTURE0);
    gl.blendFunc(gl.ONE, gl.ONE_MINUS_SRC_ALPHA);
    const fp = this.flatProg;
    if (opts.mesh || opts.arrows) {
      gl.useProgram(fp.p);
      gl.uniform2f(fp.u.u_canvas, cw, ch);
      gl.uniform3f(fp.u.u_view, 1, 0, 0);
    }
    if (opts.mesh) {
      gl.uniform4fv(fp.u.u_color, premul(MESH_COLOR));
      gl.bindVertexArray(this.edgeVao);
      for (const i of pose.order) {
        const [first, count] = this.edgeRange[i];
        if (opts.visible[i] && count) gl.drawElements(gl.LINES, count, gl.UNSIGNED_INT, 4 * first);
      }
    }
    if (opts.arrows && opts.arrows.length) {
      gl.uniform4fv(fp.u.u_color, premul(ARROW_COLOR));
      gl.bindVertexArray(this.arrowVao);
      gl.vertexAttrib2f(1, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, this.arrowBuf);
      gl.bufferData(gl.ARRAY_BUFFER, opts.arrows, gl.STREAM_DRAW);
      gl.drawArrays(gl.TRIANGLES, 0, opts.arrows.length / 2);
    }
    gl.bindVertexArray(null);
  }

  // Renders at output size (outW x outH) through a SUPERSAMPLE x framebuffer resolved by
  // a linear blit (an exact 2x2 box at 2x), and returns premultiplied RGBA rows top-down.
  renderPixels(pose, outW, outH, opts) {
    const gl = this.gl;
    const make = (w, h) => {
      const fb = gl.createFramebuffer();
      const rb = gl.createRenderbuffer();
      gl.bindRenderbuffer(gl.RENDERBUFFER, rb);
      gl.renderbufferStorage(gl.RENDERBUFFER, gl.RGBA8, w, h);
      gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
      gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.RENDERBUFFER, rb);
      return [fb, rb];
    };
    const bw = outW * SUPERSAMPLE;
    const bh = outH * SUPERSAMPLE;
    const [big, bigRb] = make(bw, bh);
    this.draw(pose, bw, bh, opts);
    const [small, smallRb] = make(outW, outH);
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, big);
    gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, small);
    gl.blitFramebuffer(0, 0, bw, bh, 0, 0, outW, outH, gl.COLOR_BUFFER_BIT, gl.LINEAR);
    gl.bindFramebuffer(gl.FRAMEBUFFER, small);
    const px = readRows(gl, outW, outH);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.deleteFramebuffer(big);
    gl.deleteFramebuffer(small);
    gl.deleteRenderbuffer(bigRb);
    gl.deleteRenderbuffer(smallRb);
    return px;
  }
}

// The bound framebuffer's pixels as RGBA rows top-down (GL reads bottom-up).
function readRows(gl, w, h) {
  const raw = new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, raw);
  const out = new Uint8Array(raw.length);
  const row = w * 4;
  for (let y = 0; y < h; y++) out.set(raw.subarray((h - 1 - y) * row, (h - y) * row), y * row);
  return out;
}

function base64(bytes) {
  let s = "";
  for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  return btoa(s);
}

// Moves a parameter a fraction ``a`` in [-1, 1] of the way from its default to its max
// (a > 0) or its min (a < 0), so asymmetric ranges reach both ends.
function towards(p, a) {
  return p.default + a * (a >= 0 ? p.max - p.default : p.default - p.min);
}

// Parameters the look drive moves together, and how much of the look each takes.
// x: screen right; y: screen up (Cubism's sign for AngleY and EyeBallY).
const LOOK = [
  ["ParamAngleX", 1.0, 0],
  ["ParamAngleY", 0, 1.0],
  ["ParamAngleZ", -0.25, 0],
  ["ParamBodyAngleX", 0.5, 0],
  ["ParamEyeBallX", 1.0, 0],
  ["ParamEyeBallY", 0, 1.0],
];

// Hair physics: each sway parameter a made rig has (bunraku.animate.sway) is a damped
// pendulum, frequency in Hz, that the head's change of speed kicks the other way (the
// same one as bunraku.animate.sway.pendulum_sway, which the preview loop runs): turning
// the head 30 degrees at once swings it nearly its whole range and it settles in under
// 2 s (the Cubism export's physics3.json does the like in the official framework).
const SWAY = [["ParamHairFront", 1.6], ["ParamHairSide", 1.3], ["ParamHairBack", 1.0]];
const SWAY_DAMPING = 0.25;
// What moves the head, and how much of each parameter's half range counts.
const HEAD_INPUT = [["ParamAngleX", 1.0], ["ParamAngleZ", 0.5], ["ParamBodyAngleX", 0.5], ["ParamBodyAngleZ", 0.5]];

class SwayPhysics {
  constructor(params, moving) {
    this.params = params;
    this.ids = SWAY.filter(([id]) => params.has(id) && moving.has(id));
    this.state = new Map(this.ids.map(([id]) => [id, { x: 0, v: 0 }]));
    this.head = null; // the head input at the last step, and its rate
    this.rate = 0;
  }

  headOf(values) {
    let h = 0;
    for (const [id, w] of HEAD_INPUT) {
      const p = this.params.get(id);
      if (p && p.max > p.min) h += (w * (2 * (values[id] - p.min))) / (p.max - p.min) - w;
    }
    return h;
  }

  // Advances dt seconds with the head at ``values``; writes the sway parameters into them.
  step(values, dt) {
    const h = this.headOf(values);
    if (this.head === null) this.head = h;
    dt = Math.min(Math.max(dt, 0), 0.1);
    const rate = dt > 0 ? (h - this.head) / dt : 0;
    const kick = rate - this.rate;
    this.head = h;
    this.rate = rate;
    const n = Math.max(1, Math.ceil(dt / (1 / 240)));
    const ds = dt / n;
    for (const [id, hz] of this.ids) {
      const w = 2 * Math.PI * hz;
      const st = this.state.get(id);
      st.v -= kick;
      for (let i = 0; i < n; i++) {
        st.v += (-w * w * st.x - 2 * SWAY_DAMPING * w * st.v) * ds;
        st.x += st.v * ds;
      }
      values[id] = towards(this.params.get(id), Math.max(-1, Math.min(1, st.x)));
    }
  }

  moving() {
    for (const st of this.state.values()) if (Math.abs(st.x) > 1e-3 || Math.abs(st.v) > 1e-3) return true;
    return false;
  }

  reset() {
    for (const st of this.state.values()) Object.assign(st, { x: 0, v: 0 });
    this.head = null;
    this.rate = 0;
  }
}

// The idle loop at time t seconds: {look: [x, y], breath in [0,1], blink closure in [0,1]}.
// Periods are incommensurate so the motion does not visibly repeat.
function idleAt(t) {
  const look = [0.55 * Math.sin((2 * Math.PI * t) / 9.1) + 0.15 * Math.sin((2 * Math.PI * t) / 3.7),
    0.35 * Math.sin((2 * Math.PI * t) / 6.3 + 1.0)];
  const breath = 0.5 - 0.5 * Math.cos((2 * Math.PI * t) / 3.4);
  // A blink is 80 ms closing and 120 ms opening, every 4.3 s, with a double blink every third.
  const p = t % 12.9;
  let blink = 0;
  for (const start of [1.0, 5.3, 9.6, 9.9]) {
    const q = p - start;
    if (q >= 0 && q < 0.08) blink = Math.max(blink, q / 0.08);
    else if (q >= 0.08 && q < 0.2) blink = Math.max(blink, 1 - (q - 0.08) / 0.12);
  }
  return { look, breath, blink };
}

class Viewer {
  constructor(rig, images, shaders, gl) {
    this.rig = rig;
    this.poser = new Poser(rig);
    this.gl = gl;
    this.renderer = new Renderer(gl, rig, images, shaders[0], shaders[1]);
    this.params = new Map(rig.parameters.map((p) => [p.id, p]));
    this.values = this.poser.values();
    this.visible = rig.layers.map(() => true);
    this.look = [0, 0];
    this.dragging = false;
    this.idle = false;
    this.idleT0 = 0;
    this.sway = new SwayPhysics(this.params, new Set(rig.tracks.map((t) => t.parameter)));
    this.physics = false;
    this.lastStep = null;
    this.fieldCache = new Map();
    this.frameTimes = [];
    this.drawTimes = [];
    this.lastFrame = null;
    this.rafPending = false;
    this.sliders = new Map();
    this.canvas = $("view");
    this.buildControls();
    this.fit();
    new ResizeObserver(() => this.fit()).observe($("stage"));
    setInterval(() => this.updateStats(), 250);
  }

  // --------------------------------------------------------------- controls

  buildControls() {
    const box = $("params");
    const fieldSel = $("field-param");
    const moving = new Set(this.rig.tracks.map((t) => t.parameter));
    for (const p of this.rig.parameters) {
      const div = document.createElement("div");
      div.className = "param";
      const id = `param-${p.id}`;
      const label = document.createElement("label");
      label.htmlFor = id;
      label.textContent = p.name && p.name !== p.id ? `${p.name} (${p.id})` : p.id;
      label.title = label.textContent;
      const out = document.createElement("output");
      out.htmlFor = id;
      const input = document.createElement("input");
      input.type = "range";
      input.id = id;
      input.min = String(p.min);
      input.max = String(p.max);
      // "any": values stay exact; Chromium then steps 1% per arrow key and 10% per Page key
      input.step = "any";
      input.dataset.param = p.id;
      const range = document.createElement("div");
      range.className = "range";
      range.innerHTML = `<span>${p.min}</span><span>${p.max}</span>`;
      range.setAttribute("aria-hidden", "true");
      input.addEventListener("input", () => {
        this.values[p.id] = input.valueAsNumber;
        out.value = fmt(input.valueAsNumber);
        if (moving.has(p.id)) fieldSel.value = p.id;
        this.requestDraw();
      });
      input.addEventListener("focus", () => {
        if (!moving.has(p.id) || fieldSel.value === p.id) return;
        fieldSel.value = p.id;
        if ($("field").checked) this.requestDraw();
      });
      div.append(label, out, input, range);
      box.append(div);
      this.sliders.set(p.id, { input, out, div });
      if (moving.has(p.id)) fieldSel.append(new Option(p.id, p.id));
    }
    if (!fieldSel.options.length) fieldSel.append(new Option("(no parameter moves anything)", ""));
    this.syncSliders();

    const list = $("layers");
    for (let i = this.rig.layers.length - 1; i >= 0; i--) {
      const l = this.rig.layers[i];
      const li = document.createElement("li");
      const label = document.createElement("label");
      const cb = document.createElement("input");
      cb.type = "checkbox";
      cb.checked = true;
      cb.dataset.layer = l.id;
      cb.addEventListener("change", () => {
        this.visible[i] = cb.checked;
        this.requestDraw();
      });
      const name = document.createElement("span");
      name.textContent = l.name;
      const cls = document.createElement("small");
      // where the label came from (bunraku animate --labels): name, pixels or both
      const how = (this.rig.meta.labels || {})[l.id];
      cls.textContent = how && typeof how.source === "string"
        ? `${l.cls} · ${how.source} ${Number(how.confidence).toFixed(2)}` : l.cls;
      cls.title = how ? `label from ${how.source}; the pixels say ${how.pixels || "-"}` : "";
      if (l.masks.length) {
        // clipping (Layer.masks): drawn only inside (or outside) those layers' coverage
        const names = l.masks.map((m) => (this.rig.layers.find((x) => x.id === m) || { name: m }).name);
        const clip = document.createElement("span");
        clip.className = "clip";
        clip.textContent = ` · ${l.mask_inverted ? "outside" : "clipped by"} ${l.masks.length}`;
        clip.title = `${l.mask_inverted ? "drawn outside" : "drawn inside"} ${names.join(", ")}`;
        cls.append(clip);
      }
      label.append(cb, name, cls);
      li.append(label);
      list.append(li);
    }
    const setAll = (on) => {
      for (const cb of list.querySelectorAll("input")) cb.checked = on;
      this.visible.fill(on);
      this.requestDraw();
    };
    $("layers-all").addEventListener("click", () => setAll(true));
    $("layers-none").addEventListener("click", () => setAll(false));

    $("reset").addEventListener("click", () => this.reset());
    $("snapshot").addEventListener("click", () => this.snapshot());
    $("idle").addEventListener("change", (e) => this.setIdle(e.target.checked));
    $("physics").disabled = !this.sway.ids.length;
    $("physics").addEventListener("change", (e) => this.setPhysics(e.target.checked));
    for (const id of ["mesh", "field", "field-param", "field-end"]) $(id).addEventListener("change", () => this.requestDraw());

    const c = this.canvas;
    const lookFrom = (e) => {
      const r = c.getBoundingClientRect();
      const x = (2 * (e.clientX - r.left)) / r.width - 1;
      const y = 1 - (2 * (e.clientY - r.top)) / r.height;
      this.setLook(x, y);
    };
    c.addEventListener("pointerdown", (e) => {
      this.dragging = true;
      c.setPointerCapture(e.pointerId);
      lookFrom(e);
    });
    c.addEventListener("pointermove", (e) => this.dragging && lookFrom(e));
    const end = () => (this.dragging = false);
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("keydown", (e) => {
      const step = e.shiftKey ? 0.25 : 0.1;
      const d = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, step], ArrowDown: [0, -step] }[e.key];
      if (d) this.setLook(this.look[0] + d[0], this.look[1] + d[1]);
      else if (e.key === "Home") this.setLook(0, 0);
      else return;
      e.preventDefault();
    });
  }

  syncSliders() {
    for (const [pid, s] of this.sliders) {
      s.input.value = String(this.values[pid]);
      s.out.value = fmt(this.values[pid]);
    }
  }

  // Several parameters at once: head, body and eyes follow one look direction in [-1,1]^2.
  setLook(x, y) {
    this.look = [Math.max(-1, Math.min(1, x)), Math.max(-1, Math.min(1, y))];
    for (const [pid, ax, ay] of LOOK) {
      const p = this.params.get(pid);
      if (p) this.values[pid] = towards(p, Math.max(-1, Math.min(1, ax * this.look[0] + ay * this.look[1])));
    }
    this.syncSliders();
    this.requestDraw();
  }

  setValues(vals) {
    this.values = this.poser.values({ ...this.values, ...vals });
    this.syncSliders();
    this.requestDraw();
  }

  reset() {
    this.values = this.poser.values();
    this.look = [0, 0];
    this.syncSliders();
    this.requestDraw();
  }

  setIdle(on) {
    this.idle = on;
    $("idle").checked = on;
    this.idleT0 = performance.now();
    this.lastFrame = null;
    for (const pid of this.idleParams()) this.sliders.get(pid).div.classList.toggle("driven", on);
    this.requestDraw();
  }

  setPhysics(on) {
    this.physics = on && this.sway.ids.length > 0;
    $("physics").checked = this.physics;
    this.sway.reset();
    this.lastStep = null;
    for (const [pid] of this.sway.ids) {
      this.sliders.get(pid).div.classList.toggle("driven", this.physics);
      if (!this.physics) this.values[pid] = this.params.get(pid).default;
    }
    this.syncSliders();
    this.requestDraw();
  }

  idleParams() {
    const ids = [...LOOK.map((l) => l[0]), "ParamBreath", "ParamEyeLOpen", "ParamEyeROpen"];
    return ids.filter((id) => this.params.has(id));
  }

  applyIdle(now) {
    const s = idleAt((now - this.idleT0) / 1000);
    if (!this.dragging) this.setLook(...s.look);
    const br = this.params.get("ParamBreath");
    if (br) this.values.ParamBreath = br.min + s.breath * (br.max - br.min);
    for (const id of ["ParamEyeLOpen", "ParamEyeROpen"]) {
      const p = this.params.get(id);
      // open is the default (1); a blink goes to the shut value 0, not to the minimum
      // (several real rigs go on to -0.5, which over-closes the lids)
      const shut = Math.min(Math.max(0, p ? p.min : 0), p ? p.max : 0);
      if (p) this.values[id] = p.default + s.blink * (shut - p.default);
    }
    this.syncSliders();
  }

  // --------------------------------------------------------------- drawing

  fit() {
    const r = $("stage").getBoundingClientRect();
    const { width: W, height: H } = this.rig.canvas;
    const pad = 8;
    const k = Math.max(0, Math.min((r.width - 2 * pad) / W, (r.height - 2 * pad) / H));
    const cssW = Math.max(1, Math.floor(W * k));
    const cssH = Math.max(1, Math.floor(H * k));
    const dpr = window.devicePixelRatio || 1;
    const { back } = frameSizes(this.rig.canvas, Math.round(Math.max(cssW, cssH) * dpr), this.renderer.maxSide);
    this.canvas.style.width = `${cssW}px`;
    this.canvas.style.height = `${cssH}px`;
    if (this.canvas.width !== back[0] || this.canvas.height !== back[1]) {
      this.canvas.width = back[0];
      this.canvas.height = back[1];
    }
    this.drawNow();
  }

  requestDraw() {
    if (this.rafPending) return;
    this.rafPending = true;
    requestAnimationFrame((now) => this.frame(now));
  }

  frame(now) {
    this.rafPending = false;
    if (this.idle) {
      this.applyIdle(now);
      if (this.lastFrame !== null) push(this.frameTimes, now - this.lastFrame);
      this.lastFrame = now;
    }
    if (this.physics) {
      this.sway.step(this.values, this.lastStep === null ? 1 / 60 : (now - this.lastStep) / 1000);
      this.lastStep = this.sway.moving() ? now : null;
      this.syncSliders();
    }
    this.drawNow();
    if (this.idle || (this.physics && this.sway.moving())) this.requestDraw();
  }

  overlays() {
    return { visible: this.visible, mesh: $("mesh").checked, arrows: $("field").checked ? this.arrows() : null };
  }

  drawNow() {
    const t = performance.now();
    const pose = this.poser.pose(this.values);
    this.pose = pose;
    this.gl.bindFramebuffer(this.gl.FRAMEBUFFER, null);
    this.renderer.draw(pose, this.canvas.width, this.canvas.height, this.overlays());
    push(this.drawTimes, performance.now() - t);
  }

  // The displacement field of the selected parameter: from each vertex of the current pose,
  // an arrow along the offset that parameter alone makes at its extreme (from the rest pose).
  arrows() {
    const pid = $("field-param").value;
    const p = this.params.get(pid);
    if (!p) return null;
    const end = $("field-end").value === "min" ? p.min : p.max;
    const key = `${pid}@${end}`;
    if (!this.fieldCache.has(key)) {
      const rest = this.poser.pose({}).vertices;
      const at = this.poser.pose({ [pid]: end }).vertices;
      const d = new Float64Array(rest.length);
      for (let i = 0; i < d.length; i++) d[i] = at[i] - rest[i];
      this.fieldCache.set(key, d);
    }
    const d = this.fieldCache.get(key);
    const base = this.pose.vertices;
    const starts = this.renderer.starts;
    const moving = [];
    this.rig.layers.forEach((_, li) => {
      if (!this.visible[li]) return;
      for (let v = starts[li]; v < starts[li + 1]; v++) if (Math.hypot(d[2 * v], d[2 * v + 1]) > 1e-6) moving.push(v);
    });
    const stride = Math.max(1, Math.ceil(moving.length / MAX_ARROWS));
    // Strokes are thin quads (WebGL lines are one backing pixel wide, too thin to read at
    // 2x supersampling): ARROW_WIDTH CSS px, converted to frame units.
    const cssPerFrame = Math.max(parseFloat(this.canvas.style.width), parseFloat(this.canvas.style.height)) / 2;
    const hw = ARROW_WIDTH / 2 / cssPerFrame;
    const tris = [];
    const stroke = (x0, y0, x1, y1) => {
      const l = Math.hypot(x1 - x0, y1 - y0) || 1;
      const nx = (-(y1 - y0) / l) * hw;
      const ny = ((x1 - x0) / l) * hw;
      tris.push(x0 + nx, y0 + ny, x0 - nx, y0 - ny, x1 + nx, y1 + ny, x1 + nx, y1 + ny, x0 - nx, y0 - ny, x1 - nx, y1 - ny);
    };
    const [c, s] = [Math.cos(0.436), Math.sin(0.436)];
    for (let n = 0; n < moving.length; n += stride) {
      const v = moving[n];
      const [x, y, dx, dy] = [base[2 * v], base[2 * v + 1], d[2 * v], d[2 * v + 1]];
      const len = Math.hypot(dx, dy);
      const hx = x + dx;
      const hy = y + dy;
      // head: two strokes at +-25 degrees back from the tip, 35% of the shaft, at most 3% of the frame
      const hl = Math.min(0.35 * len, 0.03) / len;
      stroke(x, y, hx, hy);
      stroke(hx, hy, hx - hl * (c * dx - s * dy), hy - hl * (s * dx + c * dy));
      stroke(hx, hy, hx - hl * (c * dx + s * dy), hy - hl * (-s * dx + c * dy));
    }
    return new Float32Array(tris);
  }

  // The current pose at the rig's canvas size, overlays excluded, as straight-alpha PNG.
  async snapshot() {
    const { width, height, data } = this.snapshotPixels();
    const straight = new Uint8ClampedArray(data.length);
    for (let i = 0; i < data.length; i += 4) {
      const a = data[i + 3];
      if (a === 0) continue;
      for (let c = 0; c < 3; c++) straight[i + c] = Math.round((255 * data[i + c]) / a);
      straight[i + 3] = a;
    }
    const cv = document.createElement("canvas");
    cv.width = width;
    cv.height = height;
    cv.getContext("2d").putImageData(new ImageData(straight, width, height), 0, 0);
    const blob = await new Promise((ok) => cv.toBlob(ok, "image/png"));
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    const name = [this.rig.meta.name, this.rig.meta.source].find((v) => typeof v === "string") || "bunraku";
    a.download = `${name.replace(/[^\w.-]+/g, "_")}-snapshot.png`;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  }

  snapshotPixels() {
    const { width, height } = this.rig.canvas;
    const { out } = frameSizes(this.rig.canvas, Math.min(Math.max(width, height), this.renderer.maxSide / SUPERSAMPLE));
    const pose = this.poser.pose(this.values);
    const data = this.renderer.renderPixels(pose, out[0], out[1], { visible: this.visible, mesh: false, arrows: null });
    this.drawNow(); // the canvas is the default framebuffer; leave it showing the view
    return { width: out[0], height: out[1], data };
  }

  updateStats() {
    $("frame-ms").value = this.idle && this.frameTimes.length ? median(this.frameTimes).toFixed(1) : "–";
    $("draw-ms").value = this.drawTimes.length ? median(this.drawTimes).toFixed(2) : "–";
  }
}

function push(arr, v) {
  arr.push(v);
  if (arr.length > STATS_WINDOW) arr.shift();
}

function fmt(v) {
  return Math.abs(v) >= 100 ? v.toFixed(0) : Math.abs(v) >= 10 ? v.toFixed(1) : v.toFixed(2);
}

async function main() {
  const canvas = $("view");
  const gl = canvas.getContext("webgl2", {
    alpha: true, premultipliedAlpha: true, antialias: false, depth: false, stencil: false,
    preserveDrawingBuffer: false,
  });
  if (!gl) throw new Error("this browser cannot create a WebGL2 context (needed to draw the rig)");
  const [bundle, vert, frag] = await Promise.all([loadBundle(BUNDLE), fetchShader("layer.vert"), fetchShader("layer.frag")]);
  const viewer = new Viewer(bundle.rig, bundle.images, [vert, frag], gl);
  canvas.addEventListener("webglcontextlost", () => showError(new Error("the WebGL context was lost; reload the page")));
  const title = [bundle.rig.meta.name, bundle.rig.meta.source].find((v) => typeof v === "string") || "";
  $("title").textContent = title;
  if (title) document.title = `${title} — Bunraku viewer`;
  // since navigation start: HTML, modules, both bundle fetches, textures, upload, first frame
  const loadMs = performance.now();
  $("load-ms").value = loadMs.toFixed(0);
  document.body.dataset.state = "ready";
  return { viewer, loadMs };
}

// Scripting and test hooks (the browser tests and benchmarks/bench_viewer.py drive these).
const ready = main().then(
  ({ viewer, loadMs }) => {
    Object.assign(window.bunraku, {
      viewer,
      loadMs,
      values: () => ({ ...viewer.values }),
      setValues: (v) => viewer.setValues(v),
      setPhysics: (on) => viewer.setPhysics(on),
      // the on-screen backing store, drawn now: premultiplied RGBA, rows top-down, base64
      readCanvas: () => {
        viewer.drawNow();
        const gl = viewer.gl;
        return { width: gl.drawingBufferWidth, height: gl.drawingBufferHeight,
          data: base64(readRows(gl, gl.drawingBufferWidth, gl.drawingBufferHeight)) };
      },
      snapshotPixels: () => {
        const s = viewer.snapshotPixels();
        return { width: s.width, height: s.height, data: base64(s.data) };
      },
      // ``n`` draws of the on-screen canvas, each waited for (a 1-pixel read), varying pose
      bench: (n) => {
        const gl = viewer.gl;
        const px = new Uint8Array(4);
        const times = [];
        const p = viewer.rig.parameters[0];
        for (let i = 0; i < n; i++) {
          if (p) viewer.values[p.id] = p.min + ((p.max - p.min) * (i % 10)) / 9;
          const t = performance.now();
          viewer.drawNow();
          gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
          times.push(performance.now() - t);
        }
        viewer.reset();
        return { median_ms: median(times), width: gl.drawingBufferWidth, height: gl.drawingBufferHeight };
      },
    });
    return "ready";
  },
  (err) => {
    showError(err);
    return "error";
  },
);
window.bunraku = { ready };
