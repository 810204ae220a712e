// The tube page (/studio/tube): drag the control points of a target curve, see the designed wall t(s),
// the predicted curve under the rig's load and the shortfalls; download design.json and the tube STL.
// Plain SVG, no build step.  The editor's SVG user units are millimetres in the clamp frame (x along the
// clamped direction, y down: SVG's y axis already points down, the way the rig bends the tube).
//
// Test hooks: window.tube = {ready, last, updates, screenOfControl(i) -> {x, y}} (client pixels).

const SVG_NS = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);

// --- server access ------------------------------------------------------------------------------------
// With a token the server's cookie rides along; a token in the page's #token= is sent as well.
const hashToken = new URLSearchParams(location.hash.replace(/^#/, "")).get("token");

function detailText(body, fallback) {
  const d = body && body.detail;
  if (typeof d === "string") return d;
  if (d && typeof d === "object" && typeof d.detail === "string") return d.detail;
  if (Array.isArray(d)) return d.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("; ");
  return fallback;
}

async function api(method, url, body) {
  const headers = {};
  if (hashToken) headers.Authorization = `Bearer ${hashToken}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let resp;
  try {
    resp = await fetch(url, { method, headers, body: body === undefined ? undefined : JSON.stringify(body),
                              credentials: "same-origin" });
  } catch (err) {
    throw new Error(`the server cannot be reached (${err.message})`);
  }
  let data = null;
  try { data = await resp.json(); } catch { data = null; }
  if (!resp.ok) {
    const e = new Error(`HTTP ${resp.status}: ${detailText(data, resp.statusText || "refused")}`);
    e.status = resp.status;
    throw e;
  }
  return data;
}

// --- state --------------------------------------------------------------------------------------------
const state = {
  models: [],
  model: null,        // the chosen entry of GET /studio/api/models
  points: [],         // control points [[x, y], ...] mm
  last: null,         // the last design answer
  updates: 0,         // design answers received
  inFlight: false,
  dirty: false,
  grids: [96, 128, 192, 256],
  job: null,
  dragging: -1,
};

function freeLength() { return state.model ? state.model.free_length_mm : 90; }

function defaultPoints(L) {
  // three points of a gentle arc, scaled to L: for L = 90 mm the bend of a uniform 2 mm wall of a 10 mm tube
  // of 12.5 MPa under 0.373 N (the API tests' arc), rounded to 0.1 mm
  return [[29.9, 2.5], [59.2, 8.5], [88.2, 16.4]].map(([x, y]) => [(x * L) / 90, (y * L) / 90]);
}

function fmt(v, digits = 2) { return Number.isFinite(v) ? v.toFixed(digits) : "–"; }

// --- the editor (SVG in mm) ---------------------------------------------------------------------------
const editor = { svg: null, view: null, layers: {} };

function el(name, attrs = {}, parent = null, text = null) {
  const e = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== null) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}

function viewFor(L) {
  return { x0: -0.2 * L, x1: 1.12 * L, y0: -0.2 * L, y1: 0.66 * L };
}

function buildEditor() {
  const svg = $("editor");
  editor.svg = svg;
  svg.textContent = "";
  const L = freeLength();
  const v = viewFor(L);
  editor.view = v;
  svg.setAttribute("viewBox", `${v.x0} ${v.y0} ${v.x1 - v.x0} ${v.y1 - v.y0}`);
  // text and strokes in mm scale with the view (about 1.6 mm letters for L = 90 mm)
  svg.style.setProperty("--u", String(L / 90));
  svg.style.fontSize = `${0.018 * L}px`;
  const grid = el("g", {}, svg);
  const step = L > 150 ? 20 : 10;
  for (let x = Math.ceil(v.x0 / step) * step; x <= v.x1; x += step) {
    el("line", { x1: x, y1: v.y0, x2: x, y2: v.y1, class: x === 0 ? "axis-line" : "grid-line" }, grid);
    if (x < v.x1 - 0.06 * L) el("text", { x: x + 0.5, y: v.y1 - 1, class: "tick" }, grid, `${x} mm`);
  }
  for (let y = Math.ceil(v.y0 / step) * step; y <= v.y1; y += step) {
    el("line", { x1: v.x0, y1: y, x2: v.x1, y2: y, class: y === 0 ? "axis-line" : "grid-line" }, grid);
    if (y !== 0) el("text", { x: v.x0 + 0.8, y: y - 0.6, class: "tick" }, grid, `${y} mm`);
  }
  el("text", { x: v.x1 - 1, y: -1, class: "axis-label", "text-anchor": "end" }, grid, "x (mm)");
  el("text", { x: 1, y: v.y1 - 0.05 * L, class: "axis-label" }, grid, "y (mm), down: the rig's load");
  editor.layers.clamp = el("g", {}, svg);
  editor.layers.shade = el("g", {}, svg);
  editor.layers.tube = el("g", {}, svg);
  editor.layers.curves = el("g", {}, svg);
  editor.layers.force = el("g", {}, svg);
  editor.layers.controls = el("g", {}, svg);
  drawClamp();
  drawControls();
}

function drawClamp() {
  const g = editor.layers.clamp;
  g.textContent = "";
  const D = Number($("diameter").value) || 10;
  const grip = Math.max(0, (Number($("length").value) || 0) - freeLength());
  const vise = Math.max(grip, 8);
  el("rect", { x: -grip, y: -D / 2, width: grip, height: D, class: "gripped" }, g);
  el("rect", { x: -vise - 2, y: -D / 2 - 6, width: vise + 2, height: 6, class: "vise" }, g);
  el("rect", { x: -vise - 2, y: D / 2, width: vise + 2, height: 6, class: "vise" }, g);
  el("text", { x: -vise - 2, y: -D / 2 - 7.5, class: "vise-label" }, g, `clamp (grips ${fmt(grip, 0)} mm)`);
}

function toPath(points) {
  return points.map((p, i) => `${i ? "L" : "M"}${p[0].toFixed(3)} ${p[1].toFixed(3)}`).join(" ");
}

function drawControls() {
  // the circles are updated in place while their number stays: a point under the pointer keeps its element
  // through a drag and between the two clicks of a double-click
  const g = editor.layers.controls;
  const r = controlRadius();
  let polygon = g.querySelector("path.control-polygon");
  if (!polygon) polygon = el("path", { class: "control-polygon" }, g);
  polygon.setAttribute("d", toPath([[0, 0], ...state.points]));
  const circles = [...g.querySelectorAll("circle.control")];
  const labels = [...g.querySelectorAll("text.control-label")];
  if (circles.length !== state.points.length) {
    circles.concat(labels).forEach((n) => n.remove());
    circles.length = labels.length = 0;
    state.points.forEach((_, i) => {
      const c = el("circle", { class: "control", tabindex: 0, "data-testid": `control-${i}` }, g);
      c.dataset.index = String(i);
      circles.push(c);
      labels.push(el("text", { class: "control-label" }, g, String(i + 1)));
    });
  }
  state.points.forEach((p, i) => {
    const c = circles[i];
    c.setAttribute("cx", p[0]);
    c.setAttribute("cy", p[1]);
    c.setAttribute("r", r);
    c.setAttribute("aria-label", `control point ${i + 1}: x ${fmt(p[0], 1)} mm, y ${fmt(p[1], 1)} mm`);
    c.classList.toggle("dragging", i === state.dragging);
    labels[i].setAttribute("x", p[0] + r + 0.6);
    labels[i].setAttribute("y", p[1] - r - 0.4);
  });
  const list = $("points");
  list.textContent = "";
  for (const p of state.points) {
    const li = document.createElement("li");
    li.textContent = `x ${fmt(p[0], 1)} mm, y ${fmt(p[1], 1)} mm`;
    list.appendChild(li);
  }
}

function svgPoint(evt) {
  const m = editor.svg.getScreenCTM();
  const p = new DOMPoint(evt.clientX, evt.clientY).matrixTransform(m.inverse());
  const v = editor.view;
  return [Math.min(v.x1, Math.max(v.x0, p.x)), Math.min(v.y1, Math.max(v.y0, p.y))];
}

function screenOfControl(i) {
  const p = state.points[i];
  if (!p) throw new Error(`no control point ${i} (there are ${state.points.length})`);
  const s = new DOMPoint(p[0], p[1]).matrixTransform(editor.svg.getScreenCTM());
  return { x: s.x, y: s.y };
}

function setPoint(i, xy) {
  state.points[i] = [Math.round(xy[0] * 100) / 100, Math.round(xy[1] * 100) / 100];
  drawControls();
  schedule();
}

function wireEditor() {
  const svg = $("editor");
  svg.addEventListener("pointerdown", (evt) => {
    const t = evt.target;
    if (!(t instanceof SVGCircleElement) || t.dataset.index === undefined) return;
    evt.preventDefault();
    state.dragging = Number(t.dataset.index);
    svg.setPointerCapture(evt.pointerId);
    t.classList.add("dragging");
  });
  svg.addEventListener("pointermove", (evt) => {
    if (state.dragging < 0) return;
    setPoint(state.dragging, svgPoint(evt));
  });
  const end = (evt) => {
    if (state.dragging < 0) return;
    state.dragging = -1;
    if (svg.hasPointerCapture(evt.pointerId)) svg.releasePointerCapture(evt.pointerId);
    drawControls();
  };
  svg.addEventListener("pointerup", end);
  svg.addEventListener("pointercancel", end);
  svg.addEventListener("dblclick", (evt) => {
    // by position, not by target: the pointer capture of the clicks before retargets them to the SVG
    const xy = svgPoint(evt);
    const i = nearestControl(xy);
    if (i >= 0) removePoint(i);
    else insertPoint(xy);
  });
  svg.addEventListener("keydown", (evt) => {
    const t = evt.target;
    if (!(t instanceof SVGCircleElement) || t.dataset.index === undefined) return;
    const step = evt.shiftKey ? 5 : 0.5;
    const d = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step], ArrowDown: [0, step] }[evt.key];
    if (evt.key === "Delete" || evt.key === "Backspace") { removePoint(Number(t.dataset.index)); return; }
    if (!d) return;
    evt.preventDefault();
    const i = Number(t.dataset.index);
    setPoint(i, [state.points[i][0] + d[0], state.points[i][1] + d[1]]);
    svg.querySelector(`[data-testid="control-${i}"]`)?.focus();
  });
}

function controlRadius() { return Math.max(1.2, 0.018 * freeLength()); }

function nearestControl(xy) {
  // the control point under xy (mm), or -1
  let best = -1, bestD = 1.6 * controlRadius();
  state.points.forEach((p, i) => {
    const d = Math.hypot(p[0] - xy[0], p[1] - xy[1]);
    if (d < bestD) { bestD = d; best = i; }
  });
  return best;
}

function insertPoint(xy) {
  // where it lengthens the control polygon the least (a point between two neighbours goes between them)
  const poly = [[0, 0], ...state.points];
  const dist = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1]);
  let best = poly.length - 1, cost = dist(poly[poly.length - 1], xy);
  for (let k = 0; k + 1 < poly.length; k++) {
    const c = dist(poly[k], xy) + dist(xy, poly[k + 1]) - dist(poly[k], poly[k + 1]);
    if (c < cost) { cost = c; best = k; }
  }
  state.points.splice(best, 0, xy);
  drawControls();
  schedule();
}

function removePoint(i) {
  if (state.points.length <= 2) {
    showError("a target needs at least 2 control points (the clamp at (0, 0) is added by the server)");
    return;
  }
  state.points.splice(i, 1);
  drawControls();
  schedule();
}

function addPointButton() {
  // split the longest span of the control polygon at its middle
  const poly = [[0, 0], ...state.points];
  let k = 0, longest = -1;
  for (let j = 0; j + 1 < poly.length; j++) {
    const d = Math.hypot(poly[j + 1][0] - poly[j][0], poly[j + 1][1] - poly[j][1]);
    if (d > longest) { longest = d; k = j; }
  }
  const mid = [(poly[k][0] + poly[k + 1][0]) / 2, (poly[k][1] + poly[k + 1][1]) / 2];
  state.points.splice(k, 0, mid);
  drawControls();
  schedule();
}

// --- drawing an answer --------------------------------------------------------------------------------
function stretch(points, L, a, b) {
  // the part of a curve sampled evenly in arc length over [0, L] between s = a and s = b (mm)
  const n = points.length - 1;
  const lo = Math.max(0, Math.floor((a / L) * n)), hi = Math.min(n, Math.ceil((b / L) * n));
  return points.slice(lo, Math.max(hi, lo + 1) + 1);
}

function drawAnswer(a) {
  const L = a.free_length_mm;
  const shade = editor.layers.shade, tube = editor.layers.tube, curves = editor.layers.curves;
  shade.textContent = tube.textContent = curves.textContent = "";
  for (const sf of a.shortfalls) {
    el("path", { d: toPath(stretch(a.target_mm, L, sf.from_mm, sf.to_mm)), class: `sf-line-${sf.kind}`,
                 "stroke-width": a.diameter_mm * 1.25 }, shade);
  }
  el("path", { d: toPath(a.predicted_mm), class: "tube-body", "stroke-width": a.diameter_mm }, tube);
  el("path", { d: toPath(a.target_mm), class: "target", "data-testid": "target-curve" }, curves);
  el("path", { d: toPath(a.predicted_mm), class: "predicted", "data-testid": "predicted-curve" }, curves);
  const force = editor.layers.force;
  force.textContent = "";
  const tip = a.predicted_mm[a.predicted_mm.length - 1];
  const len = 0.12 * L;
  el("line", { x1: tip[0], y1: tip[1] + 1.5, x2: tip[0], y2: tip[1] + len - 2, class: "force" }, force);
  el("path", { d: `M${tip[0] - 1.4} ${tip[1] + len - 2.5} L${tip[0] + 1.4} ${tip[1] + len - 2.5} L${tip[0]} ${tip[1] + len} Z`,
               class: "force-head" }, force);
  el("text", { x: tip[0] - 1.8, y: tip[1] + len - 1, class: "force-label", "text-anchor": "end" }, force,
     `F = ${fmt(a.force_n, 3)} N`);
  drawWall(a);
}

function drawWall(a) {
  const svg = $("wall");
  svg.textContent = "";
  const W = 640, H = 260, m = { l: 56, r: 14, t: 14, b: 40 };
  const L = a.free_length_mm;
  const [lo, hi] = a.bounds_mm;
  const vals = a.thickness_mm.concat(a.wanted_thickness_mm.filter((v) => v !== null));
  const tTop = Math.max(hi * 1.15, Math.min(Math.max(...vals), 2 * hi) * 1.05);
  const X = (s) => m.l + (s / L) * (W - m.l - m.r);
  const Y = (t) => H - m.b - (Math.min(t, tTop) / tTop) * (H - m.t - m.b);
  el("rect", { x: X(0), y: Y(hi), width: X(L) - X(0), height: Y(lo) - Y(hi), class: "band" }, svg);
  for (const sf of a.shortfalls) {
    const x0 = X(sf.from_mm), x1 = X(Math.max(sf.to_mm, sf.from_mm + L / 180));
    el("rect", { x: x0, y: m.t, width: Math.max(2, x1 - x0), height: H - m.t - m.b, class: `sf-${sf.kind}` }, svg);
  }
  el("text", { x: X(L) - 4, y: Y(hi) - 3, class: "w-bound", "text-anchor": "end" }, svg, `thickest printable ${fmt(hi)} mm`);
  el("text", { x: X(L) - 4, y: Y(lo) + 11, class: "w-bound", "text-anchor": "end" }, svg, `thinnest ${fmt(lo)} mm`);
  const tStep = tTop > 8 ? 2 : tTop > 3 ? 1 : 0.5;
  for (let t = 0; t <= tTop + 1e-9; t += tStep) {
    el("line", { x1: X(0), y1: Y(t), x2: X(L), y2: Y(t), class: "w-grid" }, svg);
    el("text", { x: m.l - 6, y: Y(t) + 4, class: "w-tick", "text-anchor": "end" }, svg, `${fmt(t, tStep < 1 ? 1 : 0)} mm`);
  }
  const sStep = L > 150 ? 20 : 10;
  for (let s = 0; s <= L + 1e-9; s += sStep) {
    el("line", { x1: X(s), y1: H - m.b, x2: X(s), y2: H - m.b + 4, class: "w-axis" }, svg);
    el("text", { x: X(s), y: H - m.b + 16, class: "w-tick", "text-anchor": "middle" }, svg, `${s} mm`);
  }
  el("line", { x1: X(0), y1: H - m.b, x2: X(L), y2: H - m.b, class: "w-axis" }, svg);
  el("line", { x1: X(0), y1: m.t, x2: X(0), y2: H - m.b, class: "w-axis" }, svg);
  el("text", { x: (X(0) + X(L)) / 2, y: H - 6, class: "w-label", "text-anchor": "middle" }, svg, "s from the clamp (mm)");
  el("text", { x: 12, y: (m.t + H - m.b) / 2, class: "w-label", "text-anchor": "middle",
               transform: `rotate(-90 12 ${(m.t + H - m.b) / 2})` }, svg, "wall t (mm)");
  el("path", { d: a.s_mm.map((s, i) => `${i ? "L" : "M"}${X(s).toFixed(1)} ${Y(a.thickness_mm[i]).toFixed(1)}`).join(" "),
               class: "wall-line", "data-testid": "wall-line" }, svg);
  // the wanted wall: dotted, broken where no wall gives what the target asks
  let d = "", pen = false;
  a.s_mm.forEach((s, i) => {
    const t = a.wanted_thickness_mm[i];
    if (t === null) { pen = false; return; }
    d += `${pen ? "L" : "M"}${X(s).toFixed(1)} ${Y(t).toFixed(1)} `;
    pen = true;
  });
  if (d) el("path", { d, class: "wanted-line", "data-testid": "wanted-line" }, svg);
}

function showAnswer(a) {
  const tMin = Math.min(...a.thickness_mm), tMax = Math.max(...a.thickness_mm);
  $("summary").textContent =
    `${a.reachable ? "Reachable" : "Not reachable as drawn"}: wall ${fmt(tMin)}–${fmt(tMax)} mm ` +
    `(printable ${fmt(a.bounds_mm[0])}–${fmt(a.bounds_mm[1])} mm); predicted curve within ` +
    `${fmt(a.predicted_max_deviation_pct)} % of L of the target; F = ${fmt(a.force_n, 3)} N on L = ` +
    `${fmt(a.free_length_mm, 1)} mm, clamp grips ${fmt(a.clamp_mm, 1)} mm; drawn curve ` +
    `${fmt(a.drawn_length_mm, 1)} mm; designed in ${fmt(a.elapsed_ms, 0)} ms.`;
  const ul = $("shortfalls");
  ul.textContent = "";
  if (!a.shortfalls.length) {
    const li = document.createElement("li");
    li.className = "none";
    li.textContent = "none: every wall the target asks for is printable";
    ul.appendChild(li);
  }
  for (const sf of a.shortfalls) {
    const li = document.createElement("li");
    li.className = sf.kind;
    li.textContent = sf.text;
    ul.appendChild(li);
  }
  const notes = $("notes");
  notes.textContent = "";
  for (const n of a.notes) {
    const li = document.createElement("li");
    li.textContent = n;
    notes.appendChild(li);
  }
  drawAnswer(a);
  updateGridChoice(a);
}

function showError(text) {
  const box = $("error");
  box.textContent = text;
  box.hidden = !text;
}

function setStale(stale) {
  for (const id of ["wall"]) $(id).classList.toggle("stale", stale);
  editor.layers.curves?.classList.toggle("stale", stale);
  editor.layers.tube?.classList.toggle("stale", stale);
}

// --- requests: at most one design in flight, the latest state sent when it returns ----------------------
function body() {
  return {
    model: state.model ? state.model.id : "",
    diameter_mm: Number($("diameter").value),
    length_mm: Number($("length").value),
    method: $("method").value,
    control_points_mm: state.points.map((p) => [p[0], p[1]]),
  };
}

function schedule() {
  state.dirty = true;
  if (!state.inFlight) pump();
}

let firstAnswer;
const firstDone = new Promise((resolve) => { firstAnswer = resolve; });

async function pump() {
  state.inFlight = true;
  try {
    while (state.dirty) {
      state.dirty = false;
      const b = body();
      if (!b.model) { showError("no thickness model: start the service with --models <folder of model files>"); break; }
      if (!Number.isFinite(b.diameter_mm) || !Number.isFinite(b.length_mm) || $("diameter").value === "" ||
          $("length").value === "") {
        showError("diameter_mm and length_mm must be numbers of mm");
        setStale(true);
        continue;
      }
      try {
        const a = await api("POST", "/studio/api/tube/design", b);
        state.last = a;
        state.updates += 1;
        showError("");
        setStale(false);
        showAnswer(a);
      } catch (err) {
        showError(err.message);
        setStale(true);
      }
    }
  } finally {
    state.inFlight = false;
    firstAnswer();
  }
}

// --- models, inputs ------------------------------------------------------------------------------------
function describeModel(m) {
  return `${m.method}: F = ${fmt(m.force_n, 3)} N on L = ${fmt(m.free_length_mm, 1)} mm; D ` +
    `${fmt(m.diameter_range_mm[0], 1)}–${fmt(m.diameter_range_mm[1], 1)} mm; walls ` +
    `${fmt(m.t_min_mm, 1)}–${fmt(m.t_max_mm, 1)} mm`;
}

function chooseModel(id) {
  const m = state.models.find((x) => x.id === id && !x.error);
  if (!m) return;
  const sameL = state.model && state.model.free_length_mm === m.free_length_mm;
  state.model = m;
  $("model-info").textContent = describeModel(m);
  $("rule-length").textContent = `L = ${fmt(m.free_length_mm, 0)} mm`;
  const dia = $("diameter");
  dia.min = m.diameter_range_mm[0];
  dia.max = m.diameter_range_mm[1];
  const d = Number(dia.value);
  if (!(d >= m.diameter_range_mm[0] && d <= m.diameter_range_mm[1])) {
    dia.value = String(Math.round((m.diameter_range_mm[0] + m.diameter_range_mm[1]) / 2));
  }
  const len = $("length");
  len.min = String(Math.ceil(m.free_length_mm + 1));
  if (!(Number(len.value) > m.free_length_mm)) len.value = String(Math.ceil(m.free_length_mm + 10));
  if (!sameL || !state.points.length) state.points = defaultPoints(m.free_length_mm);
  buildEditor();
  schedule();
}

async function loadModels() {
  let models = [];
  try {
    models = await api("GET", "/studio/api/models");
  } catch (err) {
    showError(`cannot list the models: ${err.message}`);
    firstAnswer();
    return;
  }
  state.models = models;
  const sel = $("model");
  sel.textContent = "";
  for (const m of models) {
    const o = document.createElement("option");
    o.value = m.id;
    o.textContent = m.error ? `${m.id} (cannot be loaded)` : `${m.id} (${m.method}, L ${fmt(m.free_length_mm, 0)} mm)`;
    o.disabled = Boolean(m.error);
    sel.appendChild(o);
  }
  const usable = models.filter((m) => !m.error);
  if (!usable.length) {
    $("model-info").textContent = "no usable model";
    showError(models.length
      ? `no model can be loaded: ${models.map((m) => `${m.id}: ${m.error}`).join("; ")}`
      : "no thickness models: start the service with --models <folder of `bendlab train` model files>");
    firstAnswer();
    return;
  }
  sel.value = usable[0].id;
  chooseModel(usable[0].id);
}

async function loadInfo() {
  try {
    const info = await api("GET", "/studio/api/info");
    if (Array.isArray(info.grids) && info.grids.length) state.grids = info.grids.slice().sort((a, b) => a - b);
  } catch {
    // the page works without it: the default grids stay
  }
}

function updateGridChoice(a) {
  const sel = $("grid");
  const keep = sel.value;
  const need = a.min_grid;
  const choices = state.grids.filter((g) => g >= need);
  if (!choices.length) choices.push(need);
  const auto = choices[0];
  const wanted = [`auto:${auto}`, ...state.grids.map(String)];
  if (sel.dataset.options === wanted.join(",")) return;
  sel.dataset.options = wanted.join(",");
  sel.textContent = "";
  const o = document.createElement("option");
  o.value = "auto";
  o.textContent = `auto: ${auto} (the coarsest that resolves the ${fmt(Math.min(...a.thickness_mm))} mm wall)`;
  sel.appendChild(o);
  for (const g of state.grids) {
    const opt = document.createElement("option");
    opt.value = String(g);
    opt.textContent = g < need ? `${g} (too coarse for this wall: at least ${need})` : String(g);
    opt.disabled = g < need;
    sel.appendChild(opt);
  }
  sel.dataset.auto = String(auto);
  sel.value = [...sel.options].some((x) => x.value === keep && !x.disabled) ? keep : "auto";
}

function chosenGrid() {
  const sel = $("grid");
  return sel.value === "auto" || !sel.value ? Number(sel.dataset.auto || 256) : Number(sel.value);
}

// --- the files job -------------------------------------------------------------------------------------
async function download() {
  const btn = $("download");
  $("files").textContent = "";
  showError("");
  btn.disabled = true;
  let job;
  try {
    job = await api("POST", "/studio/api/tube/files", { ...body(), grid: chosenGrid() });
  } catch (err) {
    $("job-status").textContent = "";
    showError(`the files cannot be made: ${err.message}`);
    btn.disabled = false;
    return;
  }
  state.job = job.job;
  $("cancel").hidden = false;
  const bar = $("progress");
  bar.hidden = false;
  bar.value = 0;
  $("job-status").textContent = "starting…";
  try {
    for (;;) {
      const st = await api("GET", `/studio/api/jobs/${state.job}`);
      bar.value = st.progress;
      $("job-status").textContent = `${st.stage}: ${fmt(100 * st.progress, 0)} % ${st.message ? `– ${st.message}` : ""}`;
      if (st.state === "done") { showFiles(st.result); break; }
      if (st.state === "failed") { showError(`the files job failed: ${st.error}`); break; }
      if (st.state === "cancelled") { $("job-status").textContent = "cancelled"; break; }
      await new Promise((r) => setTimeout(r, 250));
    }
  } catch (err) {
    showError(`lost the files job: ${err.message}`);
  } finally {
    state.job = null;
    $("cancel").hidden = true;
    bar.hidden = true;
    btn.disabled = false;
  }
}

function showFiles(result) {
  const rep = result.report || {};
  $("job-status").textContent =
    `done: ${rep.watertight ? "watertight" : "NOT watertight"}, ${rep.self_intersections ?? "?"} self-intersections, ` +
    `thinnest wall ${fmt(rep.min_wall_mm)} mm at grid ${rep.grid} (cell ${fmt(rep.cell_mm, 3)} mm), ` +
    `${fmt(rep.volume_material_mm3, 0)} mm³ of material; predicted deviation ` +
    `${fmt(result.predicted_max_deviation_pct)} % of L${result.reachable ? "" : " (not reachable as drawn)"}`;
  const ul = $("files");
  ul.textContent = "";
  for (const [name, url] of Object.entries(result.files)) {
    const li = document.createElement("li");
    const a = document.createElement("a");
    a.href = url;
    a.download = name;
    a.textContent = name;
    a.dataset.testid = `file-${name}`;
    li.appendChild(a);
    ul.appendChild(li);
  }
}

async function cancelJob() {
  if (!state.job) return;
  try {
    await api("DELETE", `/studio/api/jobs/${state.job}`);
  } catch (err) {
    showError(`cannot cancel: ${err.message}`);
  }
}

// --- start ---------------------------------------------------------------------------------------------
async function start() {
  wireEditor();
  for (const id of ["diameter", "length", "method"]) {
    $(id).addEventListener("input", () => { if (id !== "method") drawClamp(); schedule(); });
  }
  $("method").addEventListener("change", schedule);
  $("model").addEventListener("change", (e) => chooseModel(e.target.value));
  $("add-point").addEventListener("click", addPointButton);
  $("remove-point").addEventListener("click", () => removePoint(state.points.length - 1));
  $("reset-points").addEventListener("click", () => {
    state.points = defaultPoints(freeLength());
    drawControls();
    schedule();
  });
  $("download").addEventListener("click", download);
  $("cancel").addEventListener("click", cancelJob);
  await Promise.all([loadInfo(), loadModels()]);
  await firstDone;
}

const ready = start();

window.tube = {
  ready,
  get last() { return state.last; },
  get updates() { return state.updates; },
  get points() { return state.points.map((p) => p.slice()); },
  screenOfControl,
};
