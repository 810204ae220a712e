// The matplotlib "jet" colormap, exactly as matplotlib builds and applies it:
// LinearSegmentedColormap('jet', _jet_data, N=256) -> a 256-entry lookup table sampled at linspace(0, 1, 256)
// from the piecewise-linear segments below; a value x in [0, 1] picks entry floor(x * 256) (x == 1 -> 255),
// below 0 / above 1 take the first / last entry; cmap(x, bytes=True) is (lut * 255) truncated to uint8.

// (x, y_left, y_right) per channel, matplotlib's _cm._jet_data
export const JET_SEGMENTS = {
  red: [[0.0, 0, 0], [0.35, 0, 0], [0.66, 1, 1], [0.89, 1, 1], [1.0, 0.5, 0.5]],
  green: [[0.0, 0, 0], [0.125, 0, 0], [0.375, 1, 1], [0.64, 1, 1], [0.91, 0, 0], [1.0, 0, 0]],
  blue: [[0.0, 0.5, 0.5], [0.11, 1, 1], [0.34, 1, 1], [0.65, 0, 0], [1.0, 0, 0]],
};
export const N = 256;

// matplotlib.colors._create_lookup_table(N, data) for one channel, with numpy's arithmetic in the same order
// (x scaled by N - 1, xind = (N - 1) * linspace(0, 1, N), linspace = i * (1 / (N - 1)) with the last = 1)
// so that the float table, hence the truncated bytes, are bit-identical to matplotlib's
function lookupTable(n, data) {
  const lut = new Float64Array(n);
  const last = data.length - 1;
  const xs = data.map((d) => d[0] * (n - 1));
  const step = 1 / (n - 1);
  for (let i = 0; i < n; i++) {
    if (i === 0) { lut[i] = data[0][2]; continue; }          // y1[0]
    if (i === n - 1) { lut[i] = data[last][1]; continue; }   // y0[-1]
    const xind = (n - 1) * (i * step);
    // np.searchsorted(x, xind, side='left'): first k with x[k] >= xind
    let k = 0;
    while (k < xs.length && xs[k] < xind) k++;
    const distance = (xind - xs[k - 1]) / (xs[k] - xs[k - 1]);
    const v = distance * (data[k][1] - data[k - 1][2]) + data[k - 1][2];
    lut[i] = Math.min(1, Math.max(0, v));
  }
  return lut;
}

// float RGB in [0, 1], N entries
export const JET_LUT_FLOAT = (() => {
  const r = lookupTable(N, JET_SEGMENTS.red), g = lookupTable(N, JET_SEGMENTS.green),
    b = lookupTable(N, JET_SEGMENTS.blue);
  const out = new Float64Array(N * 3);
  for (let i = 0; i < N; i++) { out[3 * i] = r[i]; out[3 * i + 1] = g[i]; out[3 * i + 2] = b[i]; }
  return out;
})();

// uint8 RGB, N entries: matplotlib's bytes=True truncation
export const JET_LUT = (() => {
  const out = new Uint8Array(N * 3);
  for (let i = 0; i < N * 3; i++) out[i] = Math.trunc(JET_LUT_FLOAT[i] * 255);
  return out;
})();

// the LUT index matplotlib picks for x (already normalised to [0, 1]); NaN -> -1 (matplotlib's "bad")
export function jetIndex(x) {
  if (Number.isNaN(x)) return -1;
  let xa = x * N;
  if (xa === N) xa = N - 1;
  if (xa < 0) return 0;
  if (xa >= N) return N - 1;
  return Math.trunc(xa);
}

// [r, g, b] uint8 for a value x in [0, 1] (jet(x, bytes=True)[:3])
export function jet(x) {
  const i = jetIndex(x);
  if (i < 0) return [0, 0, 0];
  return [JET_LUT[3 * i], JET_LUT[3 * i + 1], JET_LUT[3 * i + 2]];
}

// In place: out (Uint8Array, 3 per value) <- jet(Normalize(lo, hi)(values), bytes=True)[:, :3] for float32
// values (bit-identical to matplotlib); NaN values get `bad` (grey); cheap enough for 43k vertices per update.
export function colorize(values, lo, hi, out, bad = [128, 128, 128]) {
  const span = hi - lo;
  const n = values.length;
  for (let v = 0; v < n; v++) {
    const t = values[v];
    const o = 3 * v;
    if (!(t === t)) { out[o] = bad[0]; out[o + 1] = bad[1]; out[o + 2] = bad[2]; continue; }
    // matplotlib's Normalize(lo, hi) on a float32 array: (t - lo) then / (hi - lo), each rounded to float32
    const x = span > 0 ? Math.fround(Math.fround(t - lo) / span) : 0;
    let xa = x * N;
    let i;
    if (xa === N) xa = N - 1;
    if (xa < 0) i = 0; else if (xa >= N) i = N - 1; else i = xa | 0;
    const k = 3 * i;
    out[o] = JET_LUT[k]; out[o + 1] = JET_LUT[k + 1]; out[o + 2] = JET_LUT[k + 2];
  }
  return out;
}

// CSS colour of the LUT at x in [0, 1]
export function jetCss(x) {
  const [r, g, b] = jet(x);
  return `rgb(${r}, ${g}, ${b})`;
}

// "nice" tick values covering [lo, hi] (about `count` of them), for the legend
export function niceTicks(lo, hi, count = 5) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / Math.max(1, count - 1);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || 10 * mag;
  const ticks = [];
  const start = Math.ceil(lo / step - 1e-9) * step;
  for (let t = start; t <= hi + step * 1e-9; t += step) ticks.push(Math.round(t / step) * step);
  return ticks;
}
