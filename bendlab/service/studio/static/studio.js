// The design studio's 3D page (docs/studio.md): open a mesh, see its skeleton, drag it, watch the thickness
// field recoloured live, hollow the confirmed design and download it.  ES modules, no build step; three.js
// is vendored under /studio/static/vendor/three/ and resolved by the page's import map.

import { api, request, enc, pollJob, socketUrl, ApiError } from "./studio/api.js";
import { colorize, JET_LUT, niceTicks } from "./studio/colormap.js";
import { decodeGeometry, decodeField, FLAG_TOO_SOFT, FLAG_TOO_STIFF, FLAG_EXTRAPOLATES } from "./studio/frame.js";
import { dragChain, segmentLengths } from "./studio/ik.js";
import { Viewer } from "./studio/viewer.js";

const $ = (id) => document.getElementById(id);
const FIELD_TIMEOUT_MS = 15000;      // an answer later than this is given up on (the error is shown)
const DEFAULT_FORCE_N = 0.373;       // the paper's tip load when the model does not say its own

// ---------------------------------------------------------------------------------------------------
// state

const state = {
  info: null,
  meshes: [],
  models: [],
  meshId: null,         // the workspace mesh the session was opened from
  sid: null,
  session: null,        // GET /studio/api/sessions/{sid}
  nV: 0,
  rest: [],             // per branch: rest points [[x, y, z]...]
  current: [],          // per branch: the points as dragged
  lengths: [],          // per branch: rest segment lengths (the IK keeps them)
  free: [],             // per branch: may be dragged
  sectionAt: new Map(), // "branch:point" -> section
  vertexBranch: null,   // Int32Array
  loads: [],            // [{branch, force_n: [fx, fy, fz]}]
  model: null,          // model id or null
  method: "local",
  mode: "tip",          // "tip" | "point"
  plane: "view",        // "view" | "xy" | "yz" | "xz"
  grid: null,
  view: "design",
  hollow: null,         // {job, result, counts}
  clip: 0.5,
  job: null,            // the job being shown: {id, kind, handle}
};

const field = {
  seq: 0,
  wanted: false,        // a newer state than the last one sent exists
  inFlight: null,       // {seq, t0, via, timer}
  updates: 0,
  lastHeader: null,
  thickness: null,
  flags: null,
  roundTrips: [],       // ms, send -> colours written, newest last (at most 500)
  legend: null,
  socket: null,
  socketFailures: 0,
  reconnectTimer: null,
  idleWaiters: [],
  fieldWaiters: [],
};

const history = { undo: [], redo: [] };

let resolveReady;
const ready = new Promise((r) => { resolveReady = r; });
let readyDone = false;

// ---------------------------------------------------------------------------------------------------
// status line and errors: never a silent failure

function setStatus(text, kind = "") {
  const el = $("status");
  el.textContent = text;
  el.className = kind;
}

function errorText(err) {
  if (err instanceof ApiError) return err.message;
  if (err && err.message) return err.message;
  return String(err);
}

function showError(err, context) {
  const text = (context ? `${context}: ` : "") + errorText(err);
  $("error-text").textContent = text;
  $("error").hidden = false;
  setStatus(text, "bad");
  console.error(context || "studio", err);
}

function clearError() { $("error").hidden = true; $("error-text").textContent = ""; }

// run an async UI action; errors are shown, never swallowed
function guarded(fn, context) {
  return async (...args) => {
    try { return await fn(...args); } catch (e) { showError(e, context); return undefined; }
  };
}

window.addEventListener("unhandledrejection", (ev) => showError(ev.reason, "unexpected"));
window.addEventListener("error", (ev) => showError(ev.error || ev.message, "unexpected"));

function fmtBytes(n) {
  if (n >= 1 << 30) return `${(n / (1 << 30)).toFixed(1)} GiB`;
  if (n >= 1 << 20) return `${(n / (1 << 20)).toFixed(n >= 10 << 20 ? 0 : 1)} MB`;
  if (n >= 1 << 10) return `${(n / (1 << 10)).toFixed(0)} kB`;
  return `${n} bytes`;
}
const fmt = (x, d = 2) => (typeof x === "number" && Number.isFinite(x) ? x.toFixed(d) : String(x));
const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);

// ---------------------------------------------------------------------------------------------------
// the viewer and the pointer

const viewer = new Viewer($("viewport"));

let drag = null;   // {branch, index, plane, offset, before}

function currentPointsCopy(b) { return state.current[b].map((p) => p.slice()); }

function samePoints(a, b) {
  if (a.length !== b.length) return false;
  for (let i = 0; i < a.length; i++) {
    if (a[i][0] !== b[i][0] || a[i][1] !== b[i][1] || a[i][2] !== b[i][2]) return false;
  }
  return true;
}

function isMoved(b) { return !samePoints(state.current[b], state.rest[b]); }

function onPointerDown(ev) {
  if (ev.button !== 0 || !state.session || state.view !== "design") return;
  const hit = viewer.pick(ev.clientX, ev.clientY);
  if (!hit) return;                     // orbit as usual
  const { branch, index } = hit;
  if (!state.free[branch]) {
    setStatus(`branch ${branch} is pinned (it stays at rest): tick "free" in the branch list to drag it`);
    return;
  }
  if (state.mode === "tip" && index === 0) {
    setStatus(`point 0 is branch ${branch}'s root, pinned in tip mode: pick "single point" to move it`);
    return;
  }
  // this drag is ours, not the orbit's
  viewer.controls.enabled = false;
  ev.preventDefault();
  ev.stopPropagation();
  const p = state.current[branch][index];
  const plane = viewer.dragPlane(p, state.plane);
  const at = viewer.rayOnPlane(ev.clientX, ev.clientY, plane);
  const offset = at ? [p[0] - at[0], p[1] - at[1], p[2] - at[2]] : [0, 0, 0];
  drag = { branch, index, plane, offset, before: currentPointsCopy(branch), pointerId: ev.pointerId };
  try { viewer.canvas.setPointerCapture(ev.pointerId); } catch { /* synthetic events */ }
  viewer.setDragging(hit);
  setStatus(`dragging branch ${branch} point ${index} (${state.mode === "tip" ? "tip, root pinned" : "single point"}, ` +
    `${state.plane === "view" ? "plane facing the camera" : `${state.plane.toUpperCase()} plane`})`);
}

function onPointerMove(ev) {
  if (drag) {
    const at = viewer.rayOnPlane(ev.clientX, ev.clientY, drag.plane);
    if (!at) return;                     // the ray misses an edge-on plane
    const target = [at[0] + drag.offset[0], at[1] + drag.offset[1], at[2] + drag.offset[2]];
    moveTo(drag.branch, drag.index, target);
    return;
  }
  scheduleHover(ev.clientX, ev.clientY);
}

function onPointerUp(ev) {
  if (!drag) return;
  const d = drag;
  drag = null;
  try { viewer.canvas.releasePointerCapture(d.pointerId); } catch { /* already released */ }
  viewer.controls.enabled = true;
  viewer.setDragging(null);
  const after = currentPointsCopy(d.branch);
  if (!samePoints(after, d.before)) {
    pushHistory([{ branch: d.branch, before: d.before, after }], `drag branch ${d.branch}`);
    setStatus(`moved branch ${d.branch} (Ctrl+Z undoes)`);
  } else {
    setStatus("ready");
  }
  ev.stopPropagation();
}

// the drag step itself: a new position for (branch, index)
function moveTo(branch, index, target) {
  const pts = state.current[branch];
  if (state.mode === "tip") {
    state.current[branch] = dragChain(pts, index, target, { lengths: state.lengths[branch] });
  } else {
    state.current[branch] = pts.map((p, i) => (i === index ? target.slice() : p));
  }
  viewer.updateBranch(branch);
  branchRowState(branch);
  refreshLoadArrows();
  requestField();
}

let hoverPending = null;
function scheduleHover(x, y) {
  const first = hoverPending === null;
  hoverPending = [x, y];
  if (first) requestAnimationFrame(() => { const [hx, hy] = hoverPending; hoverPending = null; hover(hx, hy); });
}

let hovered = null;
function hover(x, y) {
  if (!state.session || state.view !== "design") return;
  const hit = viewer.pick(x, y);
  const key = hit ? `${hit.branch}:${hit.index}` : null;
  if (key === (hovered && `${hovered.branch}:${hovered.index}`)) return;
  hovered = hit;
  viewer.setHover(hit);
  document.querySelectorAll("#branches tr.hover").forEach((tr) => tr.classList.remove("hover"));
  if (!hit) { viewer.showLoop(null); $("hover").hidden = true; return; }
  const row = document.querySelector(`#branches tr[data-branch="${hit.branch}"]`);
  if (row) row.classList.add("hover");
  const sec = state.sectionAt.get(key);
  viewer.showLoop(sec ? sec.loop_mm : null);
  const el = $("hover");
  let text = `branch ${hit.branch}, point ${hit.index}`;
  if (!state.free[hit.branch]) text += " (pinned)";
  if (sec) {
    text += ` · section ${sec.section}, Ø ${fmt(sec.diameter_mm, 1)} mm`;
    const fs = field.lastHeader && (field.lastHeader.sections || []).find((s) => s.section === sec.section);
    if (fs) {
      text += ` · wall ${fmt(fs.thickness_mm, 2)} mm`;
      // by: how far beyond, as a ratio (> 1) for the section's first flag
      if (fs.flags) text += ` · ${flagWords(fs.flags).join(", ")}${fs.by != null && fs.by !== 1 ? ` (${fmt(fs.by, 2)}×)` : ""}`;
    }
  } else {
    text += " · no cross-section here";
  }
  el.textContent = text;
  el.hidden = false;
}

function flagWords(f) {
  const w = [];
  if (f & FLAG_TOO_SOFT) w.push("softer than the thinnest printable wall");
  if (f & FLAG_TOO_STIFF) w.push("stiffer than the thickest printable wall");
  if (f & FLAG_EXTRAPOLATES) w.push("the model extrapolates");
  return w;
}

// capture phase on the viewport: runs before OrbitControls' own pointerdown on the canvas
$("viewport").addEventListener("pointerdown", onPointerDown, true);
viewer.canvas.addEventListener("pointermove", onPointerMove);
viewer.canvas.addEventListener("pointerup", onPointerUp);
viewer.canvas.addEventListener("pointercancel", onPointerUp);
viewer.canvas.addEventListener("pointerleave", () => { if (!drag) hover(-1e9, -1e9); });

// ---------------------------------------------------------------------------------------------------
// undo / redo over whole drags (and resets)

function pushHistory(changes, label) {
  history.undo.push({ changes, label });
  if (history.undo.length > 500) history.undo.shift();
  history.redo.length = 0;
  refreshHistoryButtons();
}

function applyChanges(changes, which) {
  for (const c of changes) {
    state.current[c.branch] = c[which].map((p) => p.slice());
    const free = which === "before" ? c.freeBefore : c.freeAfter;
    if (free !== undefined) setFreeFlag(c.branch, free);
    viewer.updateBranch(c.branch);
    branchRowState(c.branch);
  }
  refreshLoadArrows();
  requestField();
}

// undo and redo move a whole drag between the two stacks, applying its "before" or "after" points
function replay(from, to, side, verb) {
  const e = from.pop();
  if (!e) return false;
  applyChanges(e.changes, side);
  to.push(e);
  refreshHistoryButtons();
  setStatus(`${verb}: ${e.label}`);
  return true;
}

function undo() { return replay(history.undo, history.redo, "before", "undid"); }

function redo() { return replay(history.redo, history.undo, "after", "redid"); }

function refreshHistoryButtons() {
  $("undo").disabled = history.undo.length === 0;
  $("redo").disabled = history.redo.length === 0;
  $("undo").title = history.undo.length ? `undo ${history.undo.at(-1).label} (Ctrl+Z)` : "Ctrl+Z";
  $("redo").title = history.redo.length ? `redo ${history.redo.at(-1).label} (Ctrl+Y)` : "Ctrl+Y";
}

$("undo").addEventListener("click", undo);
$("redo").addEventListener("click", redo);
window.addEventListener("keydown", (ev) => {
  const t = ev.target;
  const typing = t && ((t.tagName === "INPUT" && t.type !== "checkbox" && t.type !== "range") || t.tagName === "TEXTAREA");
  if (typing) return;
  if (!(ev.ctrlKey || ev.metaKey)) return;
  const k = ev.key.toLowerCase();
  if (k === "z" && !ev.shiftKey) { ev.preventDefault(); undo(); }
  else if (k === "y" || (k === "z" && ev.shiftKey)) { ev.preventDefault(); redo(); }
});

// ---------------------------------------------------------------------------------------------------
// branches: free / pinned, reset

function setFreeFlag(b, on) {
  state.free[b] = !!on;
  const cb = document.querySelector(`[data-testid="free-${b}"]`);
  if (cb) cb.checked = state.free[b];
  viewer.refreshSkeletonColours();
}

// free = may be dragged; pinned = back at rest and stays there (undoable when it moves the branch)
function setFree(b, on) {
  if (!(b >= 0 && b < state.rest.length)) throw new Error(`no branch ${b}`);
  on = !!on;
  if (!on && isMoved(b)) {
    const before = currentPointsCopy(b);
    state.current[b] = state.rest[b].map((p) => p.slice());
    pushHistory([{ branch: b, before, after: currentPointsCopy(b), freeBefore: true, freeAfter: false }],
      `pin branch ${b}`);
    setFreeFlag(b, false);
    viewer.updateBranch(b);
    branchRowState(b);
    refreshLoadArrows();
    requestField();
  } else {
    setFreeFlag(b, on);
  }
}

function resetBranch(b) {
  if (!isMoved(b)) return;
  const before = currentPointsCopy(b);
  state.current[b] = state.rest[b].map((p) => p.slice());
  pushHistory([{ branch: b, before, after: currentPointsCopy(b) }], `reset branch ${b}`);
  viewer.updateBranch(b);
  branchRowState(b);
  refreshLoadArrows();
  requestField();
  setStatus(`branch ${b} back at rest`);
}

function buildBranchTable() {
  const tbody = $("branches").querySelector("tbody");
  tbody.textContent = "";
  state.session.branches.forEach((br, b) => {
    const tr = document.createElement("tr");
    tr.dataset.branch = String(b);
    tr.innerHTML = `<td>${b}${br.terminal ? " (tip)" : ""}</td><td>${fmt(br.length_mm, 1)} mm</td>` +
      `<td><input type="checkbox" data-testid="free-${b}" ${state.free[b] ? "checked" : ""}></td>` +
      `<td><button data-testid="reset-${b}" title="back to the rest skeleton">reset branch</button></td>`;
    tr.querySelector("input").addEventListener("change", (ev) => setFree(b, ev.target.checked));
    tr.querySelector("button").addEventListener("click", () => resetBranch(b));
    tbody.appendChild(tr);
    branchRowState(b);
  });
  const sel = $("load-branch");
  sel.textContent = "";
  state.session.branches.forEach((br, b) => {
    const o = document.createElement("option");
    o.value = String(b);
    o.textContent = `branch ${b}${br.terminal ? " (tip)" : ""}, ${fmt(br.length_mm, 0)} mm`;
    sel.appendChild(o);
  });
}

function branchRowState(b) {
  const tr = document.querySelector(`#branches tr[data-branch="${b}"]`);
  if (!tr) return;
  tr.classList.toggle("moved", isMoved(b));
  const btn = tr.querySelector("button");
  if (btn) btn.disabled = !isMoved(b);
}

$("all-free").addEventListener("click", () => state.rest.forEach((_, b) => setFree(b, true)));
$("all-pinned").addEventListener("click", () => {
  const changes = [];
  state.rest.forEach((_, b) => {
    const wasFree = state.free[b];
    if (isMoved(b)) {
      changes.push({ branch: b, before: currentPointsCopy(b), after: state.rest[b].map((p) => p.slice()),
        freeBefore: wasFree, freeAfter: false });
      state.current[b] = state.rest[b].map((p) => p.slice());
      viewer.updateBranch(b);
      branchRowState(b);
    }
    setFreeFlag(b, false);
  });
  if (changes.length) { pushHistory(changes, "pin all branches"); refreshLoadArrows(); requestField(); }
});

// ---------------------------------------------------------------------------------------------------
// loads, model, method

function refreshLoads() {
  const ul = $("loads");
  ul.textContent = "";
  state.loads.forEach((l, k) => {
    const li = document.createElement("li");
    li.innerHTML = `branch ${l.branch}: (${l.force_n.map((x) => fmt(x, 3)).join(", ")}) N ` +
      `<button data-testid="remove-load-${l.branch}">remove</button>`;
    li.querySelector("button").addEventListener("click", () => {
      state.loads.splice(k, 1);
      refreshLoads();
      requestField();
    });
    ul.appendChild(li);
  });
  refreshLoadArrows();
}

function refreshLoadArrows() {
  if (!state.session) return;
  viewer.setLoadArrows(state.loads.filter((l) => state.current[l.branch]).map((l) => ({
    origin: state.current[l.branch].at(-1), force: l.force_n })));
}

// a tip load on a branch (replacing its previous one); switches the method to load-aware
function addLoad(branch, force) {
  branch = Number(branch);
  if (!(branch >= 0 && branch < state.rest.length)) throw new Error(`no branch ${branch}`);
  const f = force.map(Number);
  if (f.some((x) => !Number.isFinite(x))) throw new Error("the force needs three numbers (N)");
  state.loads = state.loads.filter((l) => l.branch !== branch);
  state.loads.push({ branch, force_n: f });
  refreshLoads();
  setMethod("load-aware");
  requestField();
  setStatus(`tip load (${f.map((x) => fmt(x, 3)).join(", ")}) N on branch ${branch}; method: load-aware`);
}

function clearLoads() { state.loads = []; refreshLoads(); requestField(); }

$("add-load").addEventListener("click", guarded(() => {
  if (!state.session) throw new Error("open a mesh first");
  addLoad($("load-branch").value, [$("load-fx").value, $("load-fy").value, $("load-fz").value]);
}, "tip load"));

function selectedModel() { return state.models.find((m) => m.id === state.model) || null; }

function setModel(id) {
  state.model = id || null;
  $("model").value = state.model || "";
  const m = selectedModel();
  const note = $("model-note");
  if (!state.models.length) {
    note.textContent = "The models folder has no model: nothing can be coloured and hollowing is disabled. " +
      "Train one (bendlab model train …) and start the server with --models pointing at its folder.";
    note.className = "note warn";
  } else if (m) {
    const bits = [`${m.method}`];
    if (m.force_n != null) bits.push(`trained at ${fmt(m.force_n, 3)} N`);
    if (m.free_length_mm != null) bits.push(`free length ${fmt(m.free_length_mm, 0)} mm`);
    if (m.t_min_mm != null && m.t_max_mm != null) bits.push(`walls ${fmt(m.t_min_mm, 2)}–${fmt(m.t_max_mm, 2)} mm`);
    if (Array.isArray(m.diameter_range_mm)) bits.push(`Ø ${m.diameter_range_mm.map((x) => fmt(x, 1)).join("–")} mm`);
    note.textContent = bits.join(" · ");
    note.className = "note";
    // the default tip load: the model's force, down the vertical
    const fn = m.force_n != null ? Number(m.force_n) : DEFAULT_FORCE_N;
    if (!state.loads.length) { $("load-fx").value = "0"; $("load-fy").value = String(-fn); $("load-fz").value = "0"; }
  } else {
    note.textContent = "no model picked: nothing is coloured";
    note.className = "note warn";
  }
  refreshHollowButton();
  requestField();
}

function setMethod(m) {
  if (m !== "local" && m !== "load-aware") throw new Error(`unknown method ${m}`);
  state.method = m;
  $("method").value = m;
  requestField();
}

$("model").addEventListener("change", (ev) => setModel(ev.target.value));
$("method").addEventListener("change", (ev) => setMethod(ev.target.value));
$("drag-mode").addEventListener("change", (ev) => { state.mode = ev.target.value; });
$("plane").addEventListener("change", (ev) => { state.plane = ev.target.value; });
$("show-flags").addEventListener("change", (ev) => viewer.setShowFlags({ print: ev.target.checked }));
$("show-extra").addEventListener("change", (ev) => viewer.setShowFlags({ extrapolates: ev.target.checked }));
document.querySelectorAll("#look button").forEach((b) => b.addEventListener("click", () => viewer.lookFrom(b.dataset.look)));
$("show-skeleton").addEventListener("change", (ev) => viewer.setSkeletonVisible(ev.target.checked));
$("error-close").addEventListener("click", clearError);

// ---------------------------------------------------------------------------------------------------
// the update message and the live field

// targets: only the branches that differ from the rest skeleton, each with all its points
function targets() {
  const out = {};
  state.current.forEach((pts, b) => { if (isMoved(b)) out[String(b)] = pts.map((p) => p.slice()); });
  return out;
}

function message(seq = field.seq) {
  return { seq, model: state.model, method: state.method, targets: targets(),
    loads: state.loads.map((l) => ({ branch: l.branch, force_n: l.force_n.slice() })) };
}

function requestField() {
  field.wanted = true;
  pump();
}

// at most one message in flight: the latest state goes out when the previous answer has arrived
function pump() {
  // nothing can be computed without a session and a model: drop the wish (setModel / loadSession ask again)
  if (!state.sid || !state.model) field.wanted = false;
  if (!field.wanted || field.inFlight) { settleIdle(); return; }
  const sock = field.socket;
  if (sock && sock.readyState === WebSocket.CONNECTING) return;   // onopen pumps
  field.wanted = false;
  const seq = ++field.seq;
  const msg = message(seq);
  const sid = state.sid;
  const entry = { seq, t0: performance.now(), sid };
  entry.timer = setTimeout(() => {
    if (field.inFlight === entry) {
      field.inFlight = null;
      showError(new Error(`no answer to field update ${seq} in ${FIELD_TIMEOUT_MS / 1000} s`), "live field");
      pump();
    }
  }, FIELD_TIMEOUT_MS);
  field.inFlight = entry;
  if (sock && sock.readyState === WebSocket.OPEN) {
    entry.via = "socket";
    sock.send(JSON.stringify(msg));
  } else {
    entry.via = "http";
    request("POST", `/studio/api/sessions/${enc(sid)}/field`, { json: msg, as: "arraybuffer", what: "field update" })
      .then((buf) => onFieldAnswer(buf, entry))
      .catch((e) => { finishInFlight(entry); showError(e, "live field"); pump(); });
  }
}

function finishInFlight(entry) {
  if (field.inFlight === entry) { clearTimeout(entry.timer); field.inFlight = null; }
}

function onFieldAnswer(buf, entry) {
  if (entry && field.inFlight !== entry) return;           // given up on, or another session
  const e = field.inFlight;
  if (!e || e.sid !== state.sid) { finishInFlight(e); pump(); return; }
  let decoded;
  try {
    decoded = decodeField(buf, state.nV);
  } catch (err) {
    finishInFlight(e);
    showError(err, "live field answer");
    pump();
    return;
  }
  if (decoded.header.seq !== undefined && decoded.header.seq !== e.seq) return;   // a late answer to an older one
  applyField(decoded);
  const ms = performance.now() - e.t0;
  field.roundTrips.push(ms);
  if (field.roundTrips.length > 500) field.roundTrips.shift();
  finishInFlight(e);
  summariseField(decoded, ms, e.via);
  const waiters = field.fieldWaiters;
  field.fieldWaiters = [];
  waiters.forEach((w) => w(field.lastHeader));
  if (!readyDone && state.sid) { readyDone = true; resolveReady(readyValue()); }
  pump();
}

function onFieldError(msg) {
  const e = field.inFlight;
  if (e && (msg.seq == null || msg.seq === e.seq)) finishInFlight(e);
  showError(new Error(msg.error || JSON.stringify(msg)), `field update ${msg.seq ?? ""}`.trim());
  pump();
}

function applyField({ header, thickness, flags }) {
  const model = selectedModel();
  const legend = Array.isArray(header.legend_mm) && header.legend_mm.length === 2 ? header.legend_mm
    : [model ? model.t_min_mm : 0, model ? model.t_max_mm : 1];
  const [lo, hi] = legend;
  colorize(thickness, lo, hi, viewer.colours);     // in place: no geometry rebuild
  viewer.flags.set(flags);
  viewer.coloursChanged();
  field.lastHeader = header;
  field.thickness = thickness;
  field.flags = flags;
  field.updates++;
  if (!field.legend || field.legend[0] !== lo || field.legend[1] !== hi) drawLegend(lo, hi);
  $("legend-range").textContent = header.thickness_mm
    ? `this design: ${fmt(header.thickness_mm.min, 2)}–${fmt(header.thickness_mm.max, 2)} mm` : "";
  showRegions(header);
}

function drawLegend(lo, hi) {
  field.legend = [lo, hi];
  // the 256 LUT entries as equal steps, exactly the colours the mesh gets
  const stops = [];
  for (let i = 0; i < 256; i++) {
    const col = `rgb(${JET_LUT[3 * i]},${JET_LUT[3 * i + 1]},${JET_LUT[3 * i + 2]})`;
    stops.push(`${col} ${(i / 256 * 100).toFixed(3)}%`, `${col} ${((i + 1) / 256 * 100).toFixed(3)}%`);
  }
  $("legend-bar").style.background = `linear-gradient(to right, ${stops.join(", ")})`;
  const ticks = $("legend-ticks");
  ticks.textContent = "";
  for (const t of niceTicks(lo, hi, 6)) {
    const s = document.createElement("span");
    s.style.left = `${((t - lo) / (hi - lo)) * 100}%`;
    s.textContent = `${+t.toFixed(3)}`;
    ticks.appendChild(s);
  }
  $("legend").hidden = false;
  $("legend").dataset.lo = String(lo);
  $("legend").dataset.hi = String(hi);
}

function showRegions(header) {
  const ul = $("regions");
  ul.textContent = "";
  for (const r of header.regions || []) {
    const li = document.createElement("li");
    li.className = r.kind || "";
    li.textContent = r.message ||
      `${r.kind} on branch ${r.branch}${r.worst != null ? ` (worst ${fmt(r.worst, 2)} mm)` : ""}`;
    li.dataset.branch = String(r.branch);
    ul.appendChild(li);
  }
  const wl = $("warnings");
  wl.textContent = "";
  for (const w of header.warnings || []) {
    const li = document.createElement("li");
    li.textContent = typeof w === "string" ? w : (w.message || JSON.stringify(w));
    wl.appendChild(li);
  }
}

function median(xs) {
  if (!xs.length) return NaN;
  const s = [...xs].sort((a, b) => a - b);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : 0.5 * (s[m - 1] + s[m]);
}

function summariseField({ header, flags }, ms, via) {
  let soft = 0, stiff = 0, extra = 0;
  for (let v = 0; v < flags.length; v++) {
    const f = flags[v];
    if (f & FLAG_TOO_SOFT) soft++;
    if (f & FLAG_TOO_STIFF) stiff++;
    if (f & FLAG_EXTRAPOLATES) extra++;
  }
  const parts = [`${flags.length.toLocaleString()} vertices`];
  if (soft) parts.push(`${soft.toLocaleString()} too soft`);
  if (stiff) parts.push(`${stiff.toLocaleString()} too stiff`);
  if (extra) parts.push(`${extra.toLocaleString()} extrapolated`);
  parts.push(`round trip ${ms.toFixed(0)} ms (median ${median(field.roundTrips.slice(-50)).toFixed(0)} ms, ` +
    `server ${fmt(header.elapsed_ms, 1)} ms, ${via})`);
  $("field-summary").textContent = parts.join(" · ");
}

function settleIdle() {
  if (field.wanted || field.inFlight) return;
  const w = field.idleWaiters;
  field.idleWaiters = [];
  w.forEach((f) => f());
}

// the field socket of a session; falls back to POST .../field while it is down
function connectSocket(sid) {
  closeSocket();
  let sock;
  try {
    sock = new WebSocket(socketUrl(`/studio/ws/${enc(sid)}`));
  } catch (e) {
    showError(e, "field socket");
    return;
  }
  sock.binaryType = "arraybuffer";
  field.socket = sock;
  sock.onopen = () => {
    if (field.socket !== sock) return;
    field.socketFailures = 0;
    pump();
  };
  sock.onmessage = (ev) => {
    if (field.socket !== sock) return;
    if (typeof ev.data === "string") {
      let msg;
      try { msg = JSON.parse(ev.data); } catch { msg = { error: ev.data }; }
      onFieldError(msg);
    } else {
      onFieldAnswer(ev.data, field.inFlight);
    }
  };
  sock.onclose = (ev) => {
    if (field.socket !== sock) return;
    field.socket = null;
    const e = field.inFlight;
    if (e && e.via === "socket") { finishInFlight(e); field.wanted = true; }
    field.socketFailures++;
    const why = `the field socket closed (code ${ev.code}${ev.reason ? `: ${ev.reason}` : ""})`;
    if (ev.code === 1008 || ev.code === 4401 || ev.code === 4403) showError(new Error(`${why}; the server refused it`), "live field");
    else setStatus(`${why}; updates go over HTTP until it reconnects`, "busy");
    if (state.sid === sid && field.socketFailures <= 5) {
      clearTimeout(field.reconnectTimer);
      field.reconnectTimer = setTimeout(() => { if (state.sid === sid) connectSocket(sid); },
        500 * 2 ** Math.min(5, field.socketFailures));
    }
    pump();
  };
}

function closeSocket() {
  clearTimeout(field.reconnectTimer);
  const s = field.socket;
  field.socket = null;
  if (s) { try { s.close(1000, "session changed"); } catch { /* closed */ } }
}

// ---------------------------------------------------------------------------------------------------
// jobs: progress bar with stage, message and cancel

async function runJob(jid, title) {
  const box = $("job");
  $("job-title").textContent = title;
  $("progress").value = 0;
  $("progress-text").textContent = "queued";
  $("cancel").disabled = false;
  box.hidden = false;
  const handle = pollJob(jid, (job) => {
    const p = Number(job.progress);
    if (Number.isFinite(p)) $("progress").value = Math.max(0, Math.min(1, p));
    $("progress-text").textContent =
      `${job.state}${job.stage ? ` · ${job.stage}` : ""}${job.message ? ` · ${job.message}` : ""}` +
      (Number.isFinite(p) ? ` (${Math.round(100 * p)} %)` : "");
    setStatus(`${title}: ${job.stage || job.state}${job.message ? ` — ${job.message}` : ""}`, "busy");
  });
  state.job = { id: jid, title, handle };
  try {
    const job = await handle.promise;
    if (job.state === "failed") throw new Error(`${title} failed: ${job.error || job.message || "no reason given"}`);
    if (job.state === "cancelled") setStatus(`${title}: cancelled`);
    return job;
  } finally {
    state.job = null;
    box.hidden = true;
  }
}

$("cancel").addEventListener("click", guarded(async () => {
  const j = state.job;
  if (!j) return;
  $("cancel").disabled = true;
  $("progress-text").textContent = "cancelling…";
  await j.handle.cancel();
}, "cancel"));

// ---------------------------------------------------------------------------------------------------
// meshes: list, upload, refusal reasons, repair, open

// a problem's details: its message, or "key value" pairs
function problemDetails(v) {
  if (v == null) return "";
  if (typeof v !== "object") return String(v);
  if (Array.isArray(v)) return v.map(problemDetails).join(", ");
  if (typeof v.message === "string") return v.message;
  return Object.entries(v).map(([k, x]) =>
    `${k.replace(/_/g, " ")} ${typeof x === "object" ? JSON.stringify(x) : x}`).join(", ");
}

function problemsHtml(body) {
  const items = [];
  const p = body && body.problems;
  if (Array.isArray(p)) {
    for (const x of p) items.push(typeof x === "string" ? x : problemDetails(x));
  } else if (p && typeof p === "object") {
    for (const [k, v] of Object.entries(p)) items.push(`${k.replace(/_/g, " ")}: ${problemDetails(v)}`);
  } else if (p != null) {
    items.push(String(p));
  }
  const hint = items.length ? "" : '<div class="note">If the mesh is not in mm, give its longest side under ' +
    "“Scale” and press Open again.</div>";
  return `<strong>${esc(body && body.detail ? (typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail)) : "the mesh was refused")}</strong>` +
    (items.length ? `<ul>${items.map((i) => `<li>${esc(i)}</li>`).join("")}</ul>` : "") + hint;
}

let repairTarget = null;

function showProblems(id, body) {
  // a 422 from FastAPI's HTTPException nests the reasons: {"detail": {"detail", "problems", ...}}
  if (body && body.detail && typeof body.detail === "object" && !Array.isArray(body.detail)) body = body.detail;
  const box = $("problems");
  box.innerHTML = problemsHtml(body);
  box.hidden = false;
  repairTarget = body && body.id ? body.id : id;
  $("repair").hidden = !(body && body.repairable) || !repairTarget;
  $("repair").textContent = repairTarget ? `Repair ${repairTarget}` : "Repair";
  setStatus(`${id}: refused, see the reasons${body && body.repairable ? " (a repair is offered)" : ""}`, "bad");
}

function clearProblems() {
  $("problems").hidden = true;
  $("problems").textContent = "";
  $("repair").hidden = true;
  repairTarget = null;
}

async function refreshMeshes(select) {
  state.meshes = await api.get("/studio/api/meshes");
  const sel = $("mesh-list");
  const keep = select || sel.value;
  sel.textContent = "";
  for (const m of state.meshes) {
    const o = document.createElement("option");
    o.value = m.id;
    o.textContent = `${m.name || m.id}${m.example ? " (example)" : ""} — ${fmtBytes(m.bytes || 0)}`;
    sel.appendChild(o);
  }
  const pick = state.meshes.find((m) => m.id === keep) || state.meshes.find((m) => m.example) ||
    state.meshes.find((m) => m.id === "armadillo") || state.meshes[0];
  if (pick) { sel.value = pick.id; meshChosen(); }
}

function meshChosen() {
  const m = state.meshes.find((x) => x.id === $("mesh-list").value);
  $("scale").value = m && m.scale_to_mm != null ? String(m.scale_to_mm) : "";
}
$("mesh-list").addEventListener("change", meshChosen);

function scaleValue() {
  const v = $("scale").value.trim();
  if (!v) return null;
  const x = Number(v);
  if (!(x > 0)) throw new Error(`the scale must be a positive length in mm, not "${v}"`);
  return x;
}

async function openMesh(id, scale) {
  clearError();
  clearProblems();
  if (!id) throw new Error("no mesh picked");
  setStatus(`opening ${id}…`, "busy");
  let r;
  try {
    r = await api.post(`/studio/api/meshes/${enc(id)}/open`, { scale_to_mm: scale === undefined ? null : scale },
      { what: `open ${id}` });
  } catch (e) {
    if (e instanceof ApiError && e.status === 422) { showProblems(id, e.body || { detail: e.detail }); return null; }
    throw e;
  }
  for (let tries = 0; r.job; tries++) {
    // the skeleton runs as a job; once it is done, opening again builds the session from the cache
    const job = await runJob(r.job, `skeleton of ${id}`);
    if (job.state !== "done") return null;
    if (tries >= 2) throw new Error(`${id}: the skeleton job finished but the server still asks for one`);
    r = await api.post(`/studio/api/meshes/${enc(id)}/open`, { scale_to_mm: scale === undefined ? null : scale },
      { what: `open ${id}` });
  }
  state.meshId = id;
  await loadSession(r.session);
  return r.session;
}

$("open").addEventListener("click", guarded(() => openMesh($("mesh-list").value, scaleValue()), "open"));

async function upload(file) {
  clearError();
  clearProblems();
  const info = state.info;
  const ext = (file.name.match(/\.[^.]+$/) || [""])[0].toLowerCase();
  if (info && info.formats && !info.formats.includes(ext)) {
    throw new Error(`${file.name}: ${ext || "no extension"} is not a mesh format the studio reads (${info.formats.join(", ")})`);
  }
  if (info && file.size > info.limits.max_upload_bytes) {
    throw new Error(`${file.name} is ${fmtBytes(file.size)}, over the ${fmtBytes(info.limits.max_upload_bytes)} upload limit`);
  }
  setStatus(`uploading ${file.name} (${fmtBytes(file.size)})…`, "busy");
  const body = await file.arrayBuffer();
  let r;
  try {
    r = await request("POST", `/studio/api/meshes?filename=${enc(file.name)}`,
      { body, contentType: "application/octet-stream", what: `upload ${file.name}` });
  } catch (e) {
    if (e instanceof ApiError && e.status === 422) {
      const stem = file.name.replace(/\.[^.]+$/, "").replace(/[^A-Za-z0-9_.-]/g, "_");
      await refreshMeshes((e.body && e.body.id) || stem).catch(() => {});
      showProblems((e.body && (e.body.id || e.body.mesh)) || stem, e.body || { detail: e.detail });
      return null;
    }
    throw e;
  }
  await refreshMeshes(r.id);
  setStatus(`uploaded ${file.name} as ${r.id}`);
  return openMesh(r.id, null);
}

$("upload").addEventListener("change", guarded(async (ev) => {
  const f = ev.target.files && ev.target.files[0];
  if (f) await upload(f);
  ev.target.value = "";
}, "upload"));

async function repair(id) {
  id = id || repairTarget;
  if (!id) throw new Error("nothing to repair");
  setStatus(`repairing ${id}…`, "busy");
  const r = await api.post(`/studio/api/meshes/${enc(id)}/repair`, {}, { what: `repair ${id}` });
  const rep = $("repair-report");
  const repairs = (r.repairs || []).map((x) => (typeof x === "string" ? x : x.message || JSON.stringify(x)));
  const mv = r.moved_mm || {};
  const before = r.problems_before ? Object.entries(r.problems_before)
    .map(([k, v]) => `${k}: ${typeof v === "object" ? JSON.stringify(v) : v}`) : [];
  rep.innerHTML = `<strong>Repaired as ${esc(r.id)}</strong>` +
    (repairs.length ? `<ul>${repairs.map((x) => `<li>${esc(x)}</li>`).join("")}</ul>` : "<div>no change was needed</div>") +
    `<div data-testid="moved">surface moved: max ${fmt(mv.max, 3)} mm, p95 ${fmt(mv.p95, 3)} mm` +
    `${mv.moved_vertices != null ? ` (${Number(mv.moved_vertices).toLocaleString()} vertices moved)` : ""}</div>` +
    (before.length ? `<div>before: ${esc(Object.entries(r.problems_before).map(([k, v]) => `${k.replace(/_/g, " ")}: ${problemDetails(v)}`).join("; "))}</div>` : "");
  rep.hidden = false;
  clearProblems();
  await refreshMeshes(r.id);
  await openMesh(r.id, null);
  return r;
}

$("repair").addEventListener("click", guarded(() => repair(), "repair"));

// ---------------------------------------------------------------------------------------------------
// the session

async function loadSession(sid) {
  if (!sid) throw new Error("the server gave no session id");
  setStatus(`loading session ${sid}…`, "busy");
  const [session, buf] = await Promise.all([
    api.get(`/studio/api/sessions/${enc(sid)}`),
    request("GET", `/studio/api/sessions/${enc(sid)}/geometry.bin`, { as: "arraybuffer", what: "geometry" }),
  ]);
  const geom = decodeGeometry(buf);
  const vb = session.vertex_branch || [];
  if (vb.length !== geom.nV) {
    throw new Error(`the session's vertex_branch has ${vb.length} entries for ${geom.nV} vertices`);
  }
  closeSocket();
  field.inFlight && finishInFlight(field.inFlight);
  field.wanted = false;
  field.lastHeader = null;
  field.thickness = null;
  field.flags = null;
  field.legend = null;
  $("legend").hidden = true;
  state.sid = sid;
  state.session = session;
  state.nV = geom.nV;
  state.rest = session.branches.map((b) => b.points_mm.map((p) => [p[0], p[1], p[2]]));
  state.current = state.rest.map((pts) => pts.map((p) => p.slice()));
  state.lengths = state.rest.map((pts) => segmentLengths(pts));
  state.free = state.rest.map(() => true);
  state.vertexBranch = Int32Array.from(vb);
  state.sectionAt = new Map();
  for (const s of session.sections || []) state.sectionAt.set(`${s.branch}:${s.point}`, s);
  state.loads = [];
  state.hollow = null;
  history.undo.length = 0;
  history.redo.length = 0;
  refreshHistoryButtons();
  viewer.setMesh(geom);
  viewer.setSkeleton(state.rest, state.current, state.free);
  viewer.showLoop(null);
  buildBranchTable();
  refreshLoads();
  resetHollowView();
  showView("design");
  const m = session.mesh || {};
  setStatus(`${m.name || state.meshId || sid}: ${geom.nV.toLocaleString()} vertices, ${geom.nF.toLocaleString()} faces, ` +
    `${state.rest.length} branches${state.model ? "" : " — no model: nothing can be coloured"}`);
  connectSocket(sid);
  requestField();
  if (!state.model && !readyDone) { readyDone = true; resolveReady(readyValue()); }
  return session;
}

function readyValue() {
  return { session: state.sid, coloured: field.updates > 0, model: state.model };
}

// ---------------------------------------------------------------------------------------------------
// hollow, cut-away view, downloads, designs

function refreshHollowButton() {
  const b = $("hollow");
  const note = $("hollow-note");
  if (!state.models.length) {
    b.disabled = true;
    note.textContent = "hollowing is disabled: the models folder has no model";
  } else if (!state.model) {
    b.disabled = true;
    note.textContent = "pick a model to hollow";
  } else {
    b.disabled = false;
    note.textContent = "";
  }
}

function fileUrl(jid, v, name) {
  if (typeof v !== "string" || !v) return `/studio/api/jobs/${enc(jid)}/files/${enc(name)}`;
  if (v.startsWith("/") || /^https?:/.test(v)) return v;
  return `/studio/api/jobs/${enc(jid)}/files/${enc(v)}`;
}

async function hollow(grid) {
  if (!state.sid) throw new Error("open a mesh first");
  if (!state.model) throw new Error("hollowing needs a model");
  grid = Number(grid || $("grid").value || (state.info && state.info.default_grid));
  const body = { grid, model: state.model, method: state.method, targets: targets(),
    loads: state.loads.map((l) => ({ branch: l.branch, force_n: l.force_n.slice() })),
    free_branches: freeBranches(), allow_thin: $("allow-thin").checked };
  setStatus(`hollowing at grid ${grid}…`, "busy");
  const r = await api.post(`/studio/api/sessions/${enc(state.sid)}/hollow`, body, { what: "hollow" });
  const jid = r.job;
  const job = await runJob(jid, `hollowing (grid ${grid})`);
  if (job.state !== "done") return job;
  const result = job.result || {};
  const files = result.files || {};
  const links = [["stl", "download-stl", "hollowed.stl"], ["3mf", "download-3mf", "hollowed.3mf"],
    ["design", "download-design", "design.json"]];
  for (const [key, tid, name] of links) {
    const a = document.querySelector(`[data-testid="${tid}"]`);
    a.href = fileUrl(jid, files[key], name);
    a.setAttribute("download", name);
    a.hidden = false;
  }
  showHollowReport(result.report || {});
  const bin = await request("GET", fileUrl(jid, files.mesh_bin, "hollowed.bin"), { as: "arraybuffer", what: "hollowed.bin" });
  const geom = decodeGeometry(bin, { withShells: true });
  const counts = viewer.setHollow(geom);
  state.hollow = { job: jid, result, counts };
  $("view-hollow").disabled = false;
  $("clip").disabled = false;
  $("clip-axis").disabled = false;
  viewer.setClipAxis($("clip-axis").value);
  showView("hollow");
  setClip(state.clip);
  viewer.lookAtCut();
  setStatus(`hollowed: ${geom.nV.toLocaleString()} vertices, ${counts.innerFaces.toLocaleString()} inner-shell faces`);
  return job;
}

function reportValue(v) {
  if (typeof v === "number") return Number.isInteger(v) ? v.toLocaleString() : fmt(v, 3);
  if (typeof v === "boolean") return v ? "yes" : "no";
  if (v == null) return "—";
  if (Array.isArray(v)) return v.length <= 6 ? v.map(reportValue).join(" × ") : `${v.slice(0, 6).map(reportValue).join(", ")}, … (${v.length})`;
  if (typeof v === "object") {
    if (typeof v.warning === "string") return v.warning;
    if (typeof v.message === "string") return v.message;
    if ("min" in v && "max" in v && Object.keys(v).length === 2) return `${reportValue(v.min)}–${reportValue(v.max)}`;
    return Object.entries(v).map(([k, x]) => `${k.replace(/_/g, " ")}: ${reportValue(x)}`).join("; ");
  }
  return String(v);
}

function showHollowReport(rep) {
  const el = $("hollow-report");
  const rows = Object.entries(rep).map(([k, v]) =>
    `<tr><td>${esc(k.replace(/_/g, " "))}</td><td>${esc(reportValue(v))}</td></tr>`);
  el.innerHTML = `<table>${rows.join("")}</table>`;
  el.hidden = false;
}

function resetHollowView() {
  $("view-hollow").disabled = true;
  $("clip").disabled = true;
  $("clip-axis").disabled = true;
  $("hollow-report").hidden = true;
  for (const t of ["download-stl", "download-3mf", "download-design"]) document.querySelector(`[data-testid="${t}"]`).hidden = true;
}

$("hollow").addEventListener("click", guarded(() => hollow(), "hollow"));

function setClip(t) {
  state.clip = Math.max(0, Math.min(1, Number(t)));
  $("clip").value = String(Math.round(state.clip * 1000));
  const at = viewer.setClip(state.clip);
  $("clip-at").textContent = at ? `${at.axis} ≤ ${fmt(at.at_mm, 1)} mm` : "";
  return at;
}
$("clip").addEventListener("input", (ev) => setClip(Number(ev.target.value) / 1000));
$("clip-axis").addEventListener("change", (ev) => { viewer.setClipAxis(ev.target.value); setClip(state.clip); viewer.lookAtCut(); });

function showView(which) {
  if (which === "hollow" && !state.hollow) throw new Error("nothing hollowed yet");
  state.view = which;
  viewer.showView(which);
  $("view-design").classList.toggle("on", which === "design");
  $("view-hollow").classList.toggle("on", which === "hollow");
  $("legend").hidden = which !== "design" || !field.legend;
  $("hover").hidden = true;
}
$("view-design").addEventListener("click", () => showView("design"));
$("view-hollow").addEventListener("click", guarded(() => showView("hollow"), "view"));

function freeBranches() { return state.free.map((f, b) => (f ? b : -1)).filter((b) => b >= 0); }

async function designDocument() {
  if (!state.sid) throw new Error("open a mesh first");
  return api.post(`/studio/api/sessions/${enc(state.sid)}/design`, { ...message(0), free_branches: freeBranches() },
    { what: "design" });
}

$("save-design").addEventListener("click", guarded(async () => {
  const doc = await designDocument();
  const blob = new Blob([JSON.stringify(doc, null, 1)], { type: "application/json" });
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  const name = state.meshId || (state.session && state.session.mesh && state.session.mesh.id) || "design";
  a.download = `${String(name).replace(/\.[^.]+$/, "").replace(/[^A-Za-z0-9_.-]+/g, "_")}-design.json`;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  setStatus(`design saved as ${a.download}`);
}, "download design"));

async function loadDesign(doc) {
  if (typeof doc === "string") doc = JSON.parse(doc);
  clearError();
  setStatus("restoring the design…", "busy");
  let r = await api.post("/studio/api/designs", doc, { what: "load design" });
  for (let tries = 0; r.job; tries++) {
    // the design's mesh needs its skeleton first: run that job, then ask again
    const job = await runJob(r.job, `skeleton of ${r.mesh || (doc.mesh && doc.mesh.name) || "the design's mesh"}`);
    if (job.state !== "done") return null;
    if (tries >= 2) throw new Error("the skeleton job finished but the server still asks for one");
    r = await api.post("/studio/api/designs", doc, { what: "load design" });
  }
  for (const n of r.notes || []) setTimeout(() => showError(new Error(n), "load design"), 0);
  if (r.mesh) { state.meshId = r.mesh; await refreshMeshes(r.mesh).catch(() => {}); }
  await loadSession(r.session);
  // targets: {"b": points} (the update message's form) or a list per branch (the document's form)
  const tg = r.targets != null ? r.targets : doc.targets;
  const changes = [];
  const apply = (b, pts) => {
    b = Number(b);
    if (!(b >= 0 && b < state.rest.length) || !Array.isArray(pts) || pts.length !== state.rest[b].length) return;
    const p = pts.map((q) => [Number(q[0]), Number(q[1]), Number(q[2])]);
    if (samePoints(p, state.rest[b])) return;
    changes.push({ branch: b, before: currentPointsCopy(b), after: p.map((q) => q.slice()) });
    state.current[b] = p;
  };
  if (Array.isArray(tg)) tg.forEach((pts, b) => apply(b, pts));
  else if (tg && typeof tg === "object") Object.entries(tg).forEach(([b, pts]) => apply(b, pts));
  const fb = Array.isArray(r.free_branches) ? r.free_branches : doc.free_branches;
  const freeList = Array.isArray(fb) ? fb.map(Number) : null;
  state.rest.forEach((_, b) => setFreeFlag(b, freeList ? freeList.includes(b) || isMoved(b) : true));
  state.rest.forEach((_, b) => { viewer.updateBranch(b); branchRowState(b); });
  state.loads = (r.loads || doc.loads || []).map((l) => ({ branch: Number(l.branch), force_n: l.force_n.map(Number) }));
  refreshLoads();
  const wantModel = r.model != null ? (typeof r.model === "object" ? r.model.id : r.model) : null;
  if (wantModel && state.models.some((m) => m.id === wantModel)) setModel(wantModel);
  else if (wantModel) showError(new Error(`the design's model "${wantModel}" is not in the models folder; colouring with "${state.model}"`), "load design");
  if (r.method) setMethod(typeof r.method === "object" ? r.method.method : r.method);
  if (changes.length) pushHistory(changes, "load design");
  requestField();
  setStatus(`design restored: ${changes.length} branch(es) moved, ${state.loads.length} load(s)`);
  return r;
}

$("load-design").addEventListener("change", guarded(async (ev) => {
  const f = ev.target.files && ev.target.files[0];
  ev.target.value = "";
  if (!f) return;
  let doc;
  try { doc = JSON.parse(await f.text()); } catch (e) { throw new Error(`${f.name} is not JSON: ${e.message}`); }
  await loadDesign(doc);
}, "load design"));

// ---------------------------------------------------------------------------------------------------
// start-up

async function start() {
  setStatus("contacting the server…", "busy");
  const [info, models] = await Promise.all([api.get("/studio/api/info"), api.get("/studio/api/models")]);
  state.info = info;
  const lim = info.limits || {};
  $("limits").textContent = `Uploads: up to ${fmtBytes(lim.max_upload_bytes)} and ` +
    `${Number(lim.max_triangles).toLocaleString()} triangles; formats ${(info.formats || []).join(" ")}`;
  $("upload").setAttribute("accept", (info.formats || []).join(","));
  const gsel = $("grid");
  gsel.textContent = "";
  for (const g of info.grids || []) {
    const o = document.createElement("option");
    o.value = String(g);
    o.textContent = `${g}³`;
    gsel.appendChild(o);
  }
  gsel.value = String(info.default_grid);
  state.grid = info.default_grid;
  gsel.addEventListener("change", () => { state.grid = Number(gsel.value); });

  state.models = models || [];
  const msel = $("model");
  msel.textContent = "";
  if (!state.models.length) {
    const o = document.createElement("option");
    o.value = "";
    o.textContent = "(no model in the models folder)";
    msel.appendChild(o);
    msel.disabled = true;
  }
  for (const m of state.models) {
    const o = document.createElement("option");
    o.value = m.id;
    o.textContent = `${m.id} (${m.method})`;
    msel.appendChild(o);
  }
  setModel(state.models.length ? state.models[0].id : null);
  await refreshMeshes();
  setStatus(state.models.length ? "pick a mesh and open it" : "no model in the models folder: nothing can be coloured");
  if (info.busy) setStatus(`a job is running in the workspace: ${info.busy.kind || ""} ${info.busy.state || ""}`.trim(), "busy");
  // ?mesh=<id> opens that mesh at once
  const want = new URLSearchParams(location.search).get("mesh");
  if (want) await openMesh(want, state.meshes.find((m) => m.id === want)?.scale_to_mm ?? null);
}

// ---------------------------------------------------------------------------------------------------
// test hooks (the browser tests drive real mouse drags through these coordinates)

function idle() {
  if (!field.wanted && !field.inFlight) return Promise.resolve();
  return new Promise((r) => field.idleWaiters.push(r));
}

function nextField() { return new Promise((r) => field.fieldWaiters.push(r)); }

window.studio = {
  ready,
  state,
  viewer,
  get lastHeader() { return field.lastHeader; },
  get updates() { return field.updates; },
  get roundTrips() { return field.roundTrips.slice(); },
  get history() { return { undo: history.undo.length, redo: history.redo.length }; },
  screenOf(branch, index) {
    const q = viewer.screenOf(state.current[branch][index]);
    return { x: q.x, y: q.y, visible: q.visible };
  },
  vertexColours() { const c = viewer.colours; return c ? Array.from(c) : []; },
  vertexFlags() { const f = viewer.flags; return f ? Array.from(f) : []; },
  thickness() { return field.thickness ? Array.from(field.thickness) : null; },
  branchVertices(b) {
    const out = [];
    const vb = state.vertexBranch;
    if (vb) for (let v = 0; v < vb.length; v++) if (vb[v] === b) out.push(v);
    return out;
  },
  setFree,
  isMoved,
  points(b) { return state.current[b].map((p) => p.slice()); },
  restPoints(b) { return state.rest[b].map((p) => p.slice()); },
  // a whole drag without the mouse: (branch, index) to target, as one undo step
  drag(branch, index, target) {
    if (!state.free[branch]) return false;
    if (state.mode === "tip" && index === 0) return false;
    const before = currentPointsCopy(branch);
    moveTo(branch, index, target);
    pushHistory([{ branch, before, after: currentPointsCopy(branch) }], `drag branch ${branch}`);
    return true;
  },
  setMode(m) { state.mode = m; $("drag-mode").value = m; },
  setPlane(p) { state.plane = p; $("plane").value = p; },
  setModel,
  setMethod,
  addLoad,
  clearLoads,
  undo,
  redo,
  resetBranch,
  targets,
  message: () => message(field.seq),
  open: (id, scale) => openMesh(id, scale),
  upload,
  repair,
  hollow,
  setClip,
  showView,
  designDocument,
  loadDesign,
  idle,
  nextField,
  median,
};

start().catch((e) => showError(e, "start"));
