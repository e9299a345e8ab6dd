// Reading a .bunraku bundle in the browser: rig.json + its one binary buffer (two fetches)
// plus one PNG per layer. The checks mirror bunraku/rig/bundle.py's load() so a broken
// bundle fails here with one sentence naming the file and the field, as it does in Python.

export const FORMAT_VERSION = 3;
// Version 1 bundles have no layer blend: their importer kept it in meta.blend_modes.
// Versions 1 and 2 have no layer masks (their importer baked clipping into the textures).
export const READABLE_VERSIONS = [1, 2, 3];
export const BLEND_MODES = ["normal", "additive", "multiply"];

export class BundleError extends Error {
  constructor(file, message) {
    super(`${file}: ${message}`);
    this.name = "BundleError";
    this.file = file;
  }
}

const DTYPES = { float32: 4, uint32: 4 };

async function fetchOk(url, file, what) {
  let res;
  try {
    res = await fetch(url, { cache: "no-store" });
  } catch (e) {
    throw new BundleError(file, `${what}: could not be fetched (${e.message}); is bunraku view still running?`);
  }
  if (!res.ok) {
    const why = res.status === 404 ? "file is missing" : `the server answered ${res.status} ${res.statusText}`;
    throw new BundleError(file, `${what}: ${why}`);
  }
  return res;
}

function check(cond, file, message) {
  if (!cond) throw new BundleError(file, message);
}

function isInt(v) {
  return Number.isInteger(v);
}

// Reads an accessor {byte_offset, dtype, shape} as a typed array of the expected shape.
// Little-endian regardless of the host (DataView), and any byte offset works.
function readArray(view, acc, shape, what, expectDtype) {
  const src = "rig.json";
  check(acc && typeof acc === "object", src, `${what}: missing accessor`);
  check(isInt(acc.byte_offset) && acc.byte_offset >= 0, src, `${what}.byte_offset: not a non-negative integer`);
  check(acc.dtype in DTYPES, src, `${what}.dtype: ${JSON.stringify(acc.dtype)} is not float32 or uint32`);
  check(!expectDtype || acc.dtype === expectDtype, src, `${what}.dtype: expected ${expectDtype}, got ${acc.dtype}`);
  check(
    Array.isArray(acc.shape) && acc.shape.length === shape.length && acc.shape.every((s, i) => s === shape[i]),
    src,
    `${what}: shape ${JSON.stringify(acc.shape)} disagrees with the counts ${JSON.stringify(shape)}`,
  );
  const n = shape.reduce((a, b) => a * b, 1);
  const end = acc.byte_offset + n * 4;
  check(end <= view.byteLength, src, `${what}: reaches byte ${end} past the buffer's ${view.byteLength} bytes`);
  if (acc.dtype === "float32") {
    const out = new Float32Array(n);
    for (let i = 0; i < n; i++) {
      const v = view.getFloat32(acc.byte_offset + 4 * i, true);
      if (!Number.isFinite(v)) throw new BundleError(src, `${what}: non-finite number`);
      out[i] = v;
    }
    return out;
  }
  const out = new Uint32Array(n);
  for (let i = 0; i < n; i++) out[i] = view.getUint32(acc.byte_offset + 4 * i, true);
  return out;
}

function finiteList(list, what, n) {
  check(Array.isArray(list) && list.every((v) => typeof v === "number" && Number.isFinite(v)), "rig.json", `${what}: expected a list of finite numbers`);
  check(n === undefined || list.length === n, "rig.json", `${what}: ${list.length} values for ${n} keys`);
  return list;
}

// Parses rig.json's document and the buffer into the plain rig the viewer uses:
// {canvas: {width, height}, parameters: [{id, name, min, default, max}],
//  layers: [{id, name, cls, part, opacity, blend, masks: string[] (ids of the layers that clip
//  it), mask_inverted, box, texture, vertices: Float32Array (2N, frame units), triangles:
//  Uint32Array (3M), uvs: Float32Array (2N)}],
//  tracks: [{layer, parameter, keys: number[], offsets: Float32Array (K*N*2, frame units),
//  opacity: number[]|null, draw_order: number[]|null}], meta}.
export function parseRig(doc, buffer, bufferName = "rig.bin") {
  const src = "rig.json";
  check(doc && typeof doc === "object" && !Array.isArray(doc), src, "top level is not an object");
  const asset = doc.asset;
  check(asset && typeof asset === "object" && "version" in asset, src, "asset.version: missing schema version");
  check(asset.format === "bunraku", src, `asset.format: ${JSON.stringify(asset.format)} is not "bunraku"`);
  check(
    READABLE_VERSIONS.includes(asset.version),
    src,
    `asset.version: schema version ${JSON.stringify(asset.version)} is not supported (this is ${FORMAT_VERSION})`,
  );
  const c = doc.canvas;
  check(c && isInt(c.width) && isInt(c.height) && c.width >= 1 && c.height >= 1, src, "canvas: width and height must be positive integers");
  check(doc.buffer && isInt(doc.buffer.byte_length), src, "buffer.byte_length: missing");
  if (buffer.byteLength !== doc.buffer.byte_length) {
    const state = buffer.byteLength < doc.buffer.byte_length ? "truncated" : "longer than declared";
    throw new BundleError(bufferName, `buffer is ${state}: ${buffer.byteLength} bytes, buffer.byte_length says ${doc.buffer.byte_length}`);
  }
  const view = new DataView(buffer);
  for (const k of ["parameters", "layers", "tracks"]) check(Array.isArray(doc[k]), src, `${k}: missing list`);

  const pids = new Set();
  const parameters = doc.parameters.map((p, i) => {
    const what = `parameters[${i}]`;
    check(p && typeof p.id === "string" && p.id.length > 0, src, `${what}.id: missing`);
    check(!pids.has(p.id), src, `${what}.id: duplicate parameter id ${JSON.stringify(p.id)}`);
    pids.add(p.id);
    const [lo, d, hi] = [p.min, p.default, p.max];
    check(
      [lo, d, hi].every((v) => typeof v === "number" && Number.isFinite(v)) && lo <= d && d <= hi && lo < hi,
      src,
      `${what} (${JSON.stringify(p.id)}): need min <= default <= max, finite, min < max`,
    );
    return { id: p.id, name: p.name || "", min: lo, default: d, max: hi };
  });

  const oldBlends = asset.version === 1 && doc.meta && typeof doc.meta === "object" && doc.meta.blend_modes
    && typeof doc.meta.blend_modes === "object" ? doc.meta.blend_modes : {};
  if (asset.version < 3) {
    check(
      !doc.layers.some((d) => d && typeof d === "object" && ("masks" in d || "mask_inverted" in d)),
      src,
      `layers: a version ${asset.version} bundle has no layer masks (that is version 3)`,
    );
  }
  const lids = new Map();
  const layers = doc.layers.map((d, i) => {
    const what = `layers[${i}]`;
    check(d && typeof d.id === "string" && d.id.length > 0, src, `${what}.id: missing`);
    check(!lids.has(d.id), src, `${what}.id: duplicate layer id`);
    const m = d.mesh;
    check(m && isInt(m.vertex_count) && isInt(m.triangle_count), src, `${what}.mesh: vertex_count and triangle_count are required`);
    const nv = m.vertex_count;
    const nt = m.triangle_count;
    const vertices = readArray(view, m.vertices, [nv, 2], `${what}.mesh.vertices`, "float32");
    const triangles = readArray(view, m.triangles, [nt, 3], `${what}.mesh.triangles`, "uint32");
    const uvs = readArray(view, m.uvs, [nv, 2], `${what}.mesh.uvs`, "float32");
    for (const t of triangles) check(t < nv, src, `${what}.mesh.triangles: index ${t} out of range (vertex_count ${nv})`);
    check(Array.isArray(d.box) && d.box.length === 4 && d.box.every(isInt), src, `${what}.box: expected four integers`);
    check(d.box[2] >= 1 && d.box[3] >= 1, src, `${what}.box: size ${d.box[2]}x${d.box[3]} is not positive`);
    check(typeof d.texture === "string" && d.texture.length > 0, src, `${what}.texture: missing`);
    const opacity = d.opacity === undefined ? 1.0 : d.opacity;
    check(typeof opacity === "number" && opacity >= 0 && opacity <= 1, src, `${what}.opacity: ${opacity} is outside [0, 1]`);
    let blend = d.blend === undefined ? "normal" : d.blend;
    if (asset.version === 1) {
      check(d.blend === undefined, src, `${what}.blend: a version 1 bundle has no layer blend (that is version 2)`);
      blend = BLEND_MODES.includes(oldBlends[d.id]) ? oldBlends[d.id] : "normal";
    }
    check(BLEND_MODES.includes(blend), src, `${what}.blend: ${JSON.stringify(blend)} is not one of ${BLEND_MODES.join(", ")}`);
    const masks = d.masks === undefined ? [] : d.masks;
    check(Array.isArray(masks) && masks.every((m) => typeof m === "string"), src, `${what}.masks: expected a list of layer ids`);
    const inverted = d.mask_inverted === undefined ? false : d.mask_inverted;
    check(typeof inverted === "boolean", src, `${what}.mask_inverted: ${JSON.stringify(inverted)} is not true or false`);
    lids.set(d.id, nv);
    return {
      id: d.id, name: d.name || d.id, cls: d.class || "", part: d.part || "", opacity, blend,
      masks, mask_inverted: inverted, box: d.box, texture: d.texture, vertices, triangles, uvs,
    };
  });
  // the checks of bunraku.rig.model.validate, once every id is known
  layers.forEach((l, i) => {
    const where = `layers[${i}] (${JSON.stringify(l.id)})`;
    for (const m of l.masks) {
      check(lids.has(m), src, `${where}.masks: no layer ${JSON.stringify(m)}`);
      check(m !== l.id, src, `${where}.masks: a layer cannot clip itself`);
    }
    check(new Set(l.masks).size === l.masks.length, src, `${where}.masks: a mask layer is listed twice`);
    check(!l.mask_inverted || l.masks.length > 0, src, `${where}.mask_inverted: set without masks`);
  });

  const seen = new Set();
  const tracks = doc.tracks.map((d, i) => {
    const what = `tracks[${i}]`;
    check(d && lids.has(d.layer), src, `${what}.layer: no layer with id ${JSON.stringify(d && d.layer)}`);
    check(pids.has(d.parameter), src, `${what}.parameter: no parameter with id ${JSON.stringify(d.parameter)}`);
    const pair = JSON.stringify([d.layer, d.parameter]);
    check(!seen.has(pair), src, `${what}: duplicate track`);
    seen.add(pair);
    const keys = finiteList(d.keys, `${what}.keys`);
    check(keys.length >= 1, src, `${what}.keys: empty`);
    for (let k = 1; k < keys.length; k++) check(keys[k] > keys[k - 1], src, `${what}.keys: must be strictly increasing`);
    const offsets = readArray(view, d.offsets, [keys.length, lids.get(d.layer), 2], `${what}.offsets`, "float32");
    const opacity = d.opacity === undefined ? null : finiteList(d.opacity, `${what}.opacity`, keys.length);
    const draw_order = d.draw_order === undefined ? null : finiteList(d.draw_order, `${what}.draw_order`, keys.length);
    return { layer: d.layer, parameter: d.parameter, keys, offsets, opacity, draw_order };
  });
  return { canvas: { width: c.width, height: c.height }, parameters, layers, tracks, meta: doc.meta || {} };
}

// Fetches and decodes one layer texture as a premultiplied ImageBitmap without colour
// management: the renderer uploads it as is and builds mipmaps in premultiplied space,
// as the offline renderer does.
async function fetchTexture(base, layer, i) {
  const what = `layers[${i}].texture`;
  const res = await fetchOk(base + layer.texture, layer.texture, what);
  const blob = await res.blob();
  let bmp;
  try {
    bmp = await createImageBitmap(blob, { premultiplyAlpha: "premultiply", colorSpaceConversion: "none" });
  } catch (e) {
    throw new BundleError(layer.texture, `${what}: unreadable PNG (${e.message || e.name})`);
  }
  const [, , w, h] = layer.box;
  if (bmp.width !== w || bmp.height !== h) {
    throw new BundleError("rig.json", `${what}: texture is ${bmp.width}x${bmp.height} but the box says ${w}x${h}`);
  }
  return bmp;
}

// Loads the bundle under URL prefix ``base`` (ending in "/"): {rig, images}.
export async function loadBundle(base) {
  const res = await fetchOk(base + "rig.json", "rig.json", "bundle");
  const text = await res.text();
  let doc;
  try {
    doc = JSON.parse(text);
  } catch (e) {
    throw new BundleError("rig.json", `invalid JSON (${e.message})`);
  }
  const uri = doc && doc.buffer && doc.buffer.uri;
  check(typeof uri === "string" && uri.length > 0, "rig.json", "buffer.uri: missing");
  const buffer = await (await fetchOk(base + uri, uri, "buffer.uri")).arrayBuffer();
  const rig = parseRig(doc, buffer, uri);
  const images = await Promise.all(rig.layers.map((l, i) => fetchTexture(base, l, i)));
  return { rig, images };
}
