// FABRIK (forward and backward reaching inverse kinematics, Aristidou & Lasenby 2011) on a polyline:
// the first point (the branch root) stays pinned, the last point reaches for the target, every segment
// keeps its length.  Pure functions over arrays of [x, y, z]; nothing here knows three.js.

function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function norm(a) { return Math.hypot(a[0], a[1], a[2]); }
export function distance(a, b) { return norm(sub(a, b)); }

// the segment lengths |p[i+1] - p[i]|
export function segmentLengths(points) {
  const out = [];
  for (let i = 0; i + 1 < points.length; i++) out.push(distance(points[i + 1], points[i]));
  return out;
}

// the point at `length` from `from` towards `towards`; when the two coincide, along `fallback`
function place(from, towards, length, fallback) {
  let d = sub(towards, from);
  let n = norm(d);
  if (!(n > 1e-12)) { d = fallback; n = norm(d) || 1; }
  const s = length / n;
  return [from[0] + d[0] * s, from[1] + d[1] * s, from[2] + d[2] * s];
}

/**
 * fabrik(points, target, {iterations = 100, tolerance = 1e-6, lengths}) -> new points (the input is not
 * modified).  points[0] stays where it is; the last point goes to the target when the chain can reach it
 * (|target - root| <= total length), else the chain is stretched straight towards the target.  `lengths`
 * defaults to the segment lengths of `points` (pass the rest lengths to stop drift over many drags).
 * tolerance is in the points' units (mm): iterations stop once |last - target| < tolerance.
 */
export function fabrik(points, target, { iterations = 100, tolerance = 1e-6, lengths } = {}) {
  const n = points.length;
  const p = points.map((q) => [q[0], q[1], q[2]]);
  if (n === 0) return p;
  if (n === 1) return p;                       // a lone root cannot move
  const d = lengths || segmentLengths(points);
  const root = p[0].slice();
  const total = d.reduce((a, b) => a + b, 0);
  const goal = [target[0], target[1], target[2]];
  // each joint's previous direction, used when a step would divide by zero
  const dirs = [];
  for (let i = 0; i + 1 < n; i++) dirs.push(sub(p[i + 1], p[i]));
  if (distance(root, goal) >= total) {
    // out of reach: straight towards the target
    for (let i = 0; i + 1 < n; i++) p[i + 1] = place(p[i], goal, d[i], dirs[i]);
    return p;
  }
  for (let it = 0; it < iterations; it++) {
    if (distance(p[n - 1], goal) < tolerance) break;
    // backward: the end at the target, back to the root
    p[n - 1] = goal.slice();
    for (let i = n - 2; i >= 0; i--) p[i] = place(p[i + 1], p[i], d[i], sub(p[i], p[i + 1]).map((x) => -x));
    // forward: the root back at its pin, out to the end
    p[0] = root.slice();
    for (let i = 0; i + 1 < n; i++) p[i + 1] = place(p[i], p[i + 1], d[i], dirs[i]);
  }
  return p;
}

/**
 * The tip drag of the studio: sample `index` of the branch goes to the target with the root pinned.
 * Points 0..index are solved by FABRIK (with the rest lengths), the points after `index` follow
 * rigidly (translated with it), so every segment keeps its length.  index 0 (the root) does not move.
 */
export function dragChain(points, index, target, { lengths, iterations = 100, tolerance = 1e-6 } = {}) {
  if (index <= 0) return points.map((q) => q.slice());
  const d = lengths || segmentLengths(points);
  const head = fabrik(points.slice(0, index + 1), target, { iterations, tolerance, lengths: d.slice(0, index) });
  const moved = sub(head[index], points[index]);
  const tail = points.slice(index + 1).map((q) => [q[0] + moved[0], q[1] + moved[1], q[2] + moved[2]]);
  return head.concat(tail);
}
