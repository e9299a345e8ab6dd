// The runtime, ported from bunraku/rig/pose.py (tests hold the two equal to 1e-5 frame
// units): per parameter, each track is linearly interpolated between the two keys that
// bracket the value (clamped at the first and last key); the offsets of several parameters
// add. Opacity and draw order combine the same way, as changes from the layer's rest value.
// Arithmetic is float64 throughout, on float32 inputs, in the same order as NumPy's.

export class UnknownParameterError extends Error {
  constructor(pid, known) {
    super(`unknown parameter ${JSON.stringify(pid)} (the rig has: ${known.join(", ") || "none"})`);
    this.name = "UnknownParameterError";
  }
}

// Bracketing segment i and blend t so that f = (1-t) f[i] + t f[i+1]; keys ascending.
export function interpWeights(keys, value) {
  const k = keys.length;
  if (k === 1) return [0, 0.0];
  const v = Math.min(Math.max(value, keys[0]), keys[k - 1]);
  // searchsorted(side="right") - 1: the last key <= v
  let lo = 0;
  let hi = k;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (keys[mid] <= v) lo = mid + 1;
    else hi = mid;
  }
  const i = Math.min(Math.max(lo - 1, 0), k - 2);
  return [i, (v - keys[i]) / (keys[i + 1] - keys[i])];
}

// A rig (as parseRig returns it) compiled for repeated posing.
export class Poser {
  constructor(rig) {
    this.rig = rig;
    this.paramIds = rig.parameters.map((p) => p.id);
    const n = rig.layers.length;
    this.starts = new Int32Array(n + 1);
    rig.layers.forEach((l, i) => (this.starts[i + 1] = this.starts[i] + l.vertices.length / 2));
    this.rest = new Float64Array(2 * this.starts[n]);
    rig.layers.forEach((l, i) => this.rest.set(l.vertices, 2 * this.starts[i]));
    this.restOpacity = Float64Array.from(rig.layers, (l) => l.opacity);
    const index = new Map(rig.layers.map((l, i) => [l.id, i]));
    // Tracks of one parameter that share a key list form one group, in first-seen order
    // (the grouping and the order of the sums follow pose.py).
    const buckets = new Map();
    for (const t of rig.tracks) {
      // keys are float32 in the Python model
      const keys = t.keys.map(Math.fround);
      const key = `${t.parameter}\u0000${keys.join(",")}`;
      if (!buckets.has(key)) buckets.set(key, { parameter: t.parameter, keys, tracks: [] });
      buckets.get(key).tracks.push(t);
    }
    this.groups = [];
    for (const b of buckets.values()) {
      const K = b.keys.length;
      let count = 0;
      for (const t of b.tracks) count += t.offsets.length / (2 * K);
      const vertexIndex = new Int32Array(count);
      const offsets = Array.from({ length: K }, () => new Float64Array(2 * count));
      const opacityLayers = [];
      const opacity = Array.from({ length: K }, () => []);
      const orderLayers = [];
      const order = Array.from({ length: K }, () => []);
      let at = 0;
      for (const t of b.tracks) {
        const li = index.get(t.layer);
        const nv = this.starts[li + 1] - this.starts[li];
        for (let v = 0; v < nv; v++) vertexIndex[at + v] = this.starts[li] + v;
        for (let k = 0; k < K; k++) offsets[k].set(t.offsets.subarray(2 * nv * k, 2 * nv * (k + 1)), 2 * at);
        at += nv;
        if (t.opacity) {
          opacityLayers.push(li);
          for (let k = 0; k < K; k++) opacity[k].push(Math.fround(t.opacity[k]) - this.restOpacity[li]);
        }
        if (t.draw_order) {
          orderLayers.push(li);
          for (let k = 0; k < K; k++) order[k].push(Math.fround(t.draw_order[k]) - li);
        }
      }
      this.groups.push({ parameter: b.parameter, keys: b.keys, vertexIndex, offsets, opacityLayers, opacity, orderLayers, order });
    }
  }

  // A partial {id: value} completed with defaults; unknown ids throw.
  values(partial = {}) {
    const out = {};
    for (const p of this.rig.parameters) out[p.id] = p.default;
    for (const [pid, v] of Object.entries(partial || {})) {
      if (!(pid in out)) throw new UnknownParameterError(pid, this.paramIds);
      out[pid] = Number(v);
    }
    return out;
  }

  // {vertices: Float64Array (2 * total vertices, frame units, layers concatenated in rig
  //  order; layer i is [2*starts[i], 2*starts[i+1])), starts, opacity: Float64Array (L,)
  //  in [0, 1], order: Int32Array (L,) layer indices back to front}.
  pose(partial = {}) {
    const vals = this.values(partial);
    const verts = Float64Array.from(this.rest);
    const L = this.rig.layers.length;
    const opacity = Float64Array.from(this.restOpacity);
    const orderValue = Float64Array.from({ length: L }, (_, i) => i);
    for (const g of this.groups) {
      const [i, t] = interpWeights(g.keys, vals[g.parameter]);
      const j = Math.min(i + 1, g.keys.length - 1);
      const a = g.offsets[i];
      const b = g.offsets[j];
      const s = 1.0 - t;
      const vi = g.vertexIndex;
      for (let n = 0; n < vi.length; n++) {
        verts[2 * vi[n]] += s * a[2 * n] + t * b[2 * n];
        verts[2 * vi[n] + 1] += s * a[2 * n + 1] + t * b[2 * n + 1];
      }
      g.opacityLayers.forEach((li, m) => (opacity[li] += s * g.opacity[i][m] + t * g.opacity[j][m]));
      g.orderLayers.forEach((li, m) => (orderValue[li] += s * g.order[i][m] + t * g.order[j][m]));
    }
    for (let l = 0; l < L; l++) opacity[l] = Math.min(Math.max(opacity[l], 0.0), 1.0);
    // stable: ties keep rig order, as np.argsort(kind="stable")
    const order = Int32Array.from(
      Array.from({ length: L }, (_, i) => i).sort((x, y) => orderValue[x] - orderValue[y] || x - y),
    );
    return { vertices: verts, starts: this.starts, opacity, order };
  }
}
