// The bench page (/bench): the campaign in progress (sample k of N, attempt, ETA), the force and vise
// traces of the test in flight as the runner records them (server-sent events from the campaign's live
// file), the hold band on the force trace, the last photo with its measured centerline (the data API's
// overlay), the results so far with failed samples and their reasons, and pause / resume / abort.
// A finished campaign is shown the same way from its file.  Plain SVG, no build step, no packages.
//
// With a token, open the page once as /bench?token=T: the server sets its cookie, which the event stream
// and the control requests carry (an EventSource cannot send an Authorization header).
//
// Test hooks: window.bench = {ready, campaign, state, pointsReceived, pointEvents, tracePoints, testId,
// counters() -> {sample, total, attempt, testId, eta}, latenciesMs, ended, events, lastFinished}.

const SVG_NS = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);

const bench = {
  ready: false, campaign: null, state: null, pointsReceived: 0, pointEvents: 0, tracePoints: 0, testId: null,
  latenciesMs: [], ended: false, events: {}, lastFinished: null,
  counters() {
    return { sample: $("sample-counter").textContent, total: (this.state && this.state.counts.planned) || 0,
             attempt: $("attempt").textContent, testId: $("test-id").textContent, eta: $("eta").textContent };
  },
};
window.bench = bench;

// --- the server ---------------------------------------------------------------------------------------
function detailText(body, fallback) {
  const d = body && body.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) return d.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("; ");
  return fallback;
}

async function api(method, url, body) {
  const headers = {};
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
    let text = detailText(data, resp.statusText || "refused");
    if (resp.status === 401) text += " (open the page as /bench?token=YOUR_TOKEN)";
    const e = new Error(`HTTP ${resp.status}: ${text}`);
    e.status = resp.status;
    throw e;
  }
  return data;
}

function showError(text) {
  $("error-text").textContent = text;
  $("error").hidden = false;
}

// --- numbers ------------------------------------------------------------------------------------------
function fmt(v, digits = 3) { return Number.isFinite(v) ? v.toFixed(digits) : "–"; }

function duration(s) {
  if (!Number.isFinite(s)) return "–";
  s = Math.max(0, Math.round(s));
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), r = s % 60;
  const mm = String(m).padStart(h ? 2 : 1, "0"), ss = String(r).padStart(2, "0");
  return h ? `${h}:${mm}:${ss}` : `${mm}:${ss}`;
}

// --- the trace of the test in flight ------------------------------------------------------------------
const trace = { testId: null, t: [], f: [], x: [], phase: [], source: "" };
let drawQueued = false;

function resetTrace(testId, source) {
  Object.assign(trace, { testId, t: [], f: [], x: [], phase: [], source });
  bench.tracePoints = 0;
  bench.testId = testId;
  queueDraw();
}

function addPoints(line) {
  if (line.test_id !== trace.testId) resetTrace(line.test_id, "live, filtered force");
  const n = line.t.length;
  for (let i = 0; i < n; i++) {
    trace.t.push(line.t[i]);
    trace.f.push(line.force_n[i] === null ? NaN : line.force_n[i]);
    trace.x.push(line.position_mm[i] === null ? NaN : line.position_mm[i]);
    trace.phase.push(line.phase[i]);
  }
  bench.pointsReceived += n;
  bench.pointEvents += 1;
  bench.tracePoints = trace.t.length;
  if (Number.isFinite(line.wall)) {
    // of the batch's newest point: taken at wall - (t_flush - t[last]), by the runner's clock (same machine)
    const taken = n && Number.isFinite(line.t_flush) ? line.wall - (line.t_flush - line.t[n - 1]) : line.wall;
    bench.latenciesMs.push(Date.now() - taken * 1000);
    if (bench.latenciesMs.length > 2000) bench.latenciesMs.shift();
  }
  if (n) {
    $("phase").textContent = line.phase[n - 1];
    $("force-now").textContent = `${fmt(trace.f[trace.f.length - 1], 4)} N`;
    $("position-now").textContent = `${fmt(trace.x[trace.x.length - 1], 3)} mm`;
  }
  queueDraw();
}

function queueDraw() {
  if (drawQueued) return;
  drawQueued = true;
  requestAnimationFrame(() => { drawQueued = false; drawCharts(); });
}

function el(name, attrs = {}, parent = null, text = null) {
  const e = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== null) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}

function niceTicks(lo, hi, n = 5) {
  const span = hi - lo || 1;
  const step0 = span / n, mag = 10 ** Math.floor(Math.log10(step0));
  const step = [1, 2, 2.5, 5, 10].map((k) => k * mag).find((s) => s >= step0) || 10 * mag;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * span; v += step) out.push(+v.toFixed(10));
  return out;
}

function chart(svg, ys, { cls, band = null, unit }) {
  const w = svg.clientWidth || 600, h = svg.clientHeight || 230;
  svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
  svg.replaceChildren();
  const m = { l: 52, r: 12, t: 8, b: 24 };
  const ts = trace.t;
  const tMax = Math.max(5, ts.length ? ts[ts.length - 1] : 0);
  let lo = Infinity, hi = -Infinity;
  for (const v of ys) if (Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (band && Number.isFinite(band.target_n)) {
    const b = Number.isFinite(band.band_n) ? band.band_n : 0;
    lo = Math.min(lo, 0, band.target_n - b); hi = Math.max(hi, band.target_n + 2 * b, band.target_n * 1.1);
  }
  if (!Number.isFinite(lo)) { lo = 0; hi = 1; }
  if (hi - lo < 1e-6) { hi = lo + 1; }
  const pad = 0.06 * (hi - lo);
  lo -= pad; hi += pad;
  const X = (t) => m.l + (t / tMax) * (w - m.l - m.r);
  const Y = (v) => h - m.b - ((v - lo) / (hi - lo)) * (h - m.t - m.b);
  for (const v of niceTicks(lo, hi)) {
    el("line", { x1: m.l, x2: w - m.r, y1: Y(v), y2: Y(v), class: "grid" }, svg);
    el("text", { x: m.l - 6, y: Y(v) + 4, "text-anchor": "end", class: "tick" }, svg, `${+v.toPrecision(4)}`);
  }
  for (const t of niceTicks(0, tMax, 8)) {
    el("text", { x: X(t), y: h - 6, "text-anchor": "middle", class: "tick" }, svg, `${t} s`);
  }
  el("line", { x1: m.l, x2: m.l, y1: m.t, y2: h - m.b, class: "axis" }, svg);
  el("line", { x1: m.l, x2: w - m.r, y1: h - m.b, y2: h - m.b, class: "axis" }, svg);
  if (band && Number.isFinite(band.target_n)) {
    if (Number.isFinite(band.band_n) && band.band_n > 0) {
      const y0 = Y(band.target_n + band.band_n), y1 = Y(band.target_n - band.band_n);
      el("rect", { x: m.l, y: y0, width: w - m.l - m.r, height: Math.max(1, y1 - y0), class: "band",
                   "data-testid": "hold-band", "data-target-n": band.target_n, "data-band-n": band.band_n }, svg);
    }
    el("line", { x1: m.l, x2: w - m.r, y1: Y(band.target_n), y2: Y(band.target_n), class: "target" }, svg);
  }
  if (!ts.length) {
    el("text", { x: w / 2, y: h / 2, "text-anchor": "middle", class: "empty" }, svg, "no trace yet");
    return;
  }
  const step = Math.max(1, Math.floor(ts.length / 3000));  // a few thousand points at most
  const pts = [];
  for (let i = 0; i < ts.length; i += step) {
    if (Number.isFinite(ys[i])) pts.push(`${X(ts[i]).toFixed(1)},${Y(ys[i]).toFixed(1)}`);
  }
  el("polyline", { points: pts.join(" "), class: cls, "data-points": ts.length, "data-unit": unit }, svg);
}

function drawCharts() {
  const st = bench.state;
  chart($("force-chart"), trace.f, { cls: "force", band: st && st.hold, unit: "N" });
  chart($("position-chart"), trace.x, { cls: "position", unit: "mm" });
  $("trace-source").textContent = trace.testId ? `${trace.testId}: ${trace.source}` : "";
}

async function loadStoredTrace(name, testId) {
  try {
    const tr = await api("GET", `/campaigns/${encodeURIComponent(name)}/tests/${encodeURIComponent(testId)}/trace`);
    if (bench.campaign !== name) return;
    resetTrace(testId, "stored trace, raw force");
    trace.t = tr.time_s.map((t) => t - (tr.time_s[0] || 0));
    trace.f = tr.force_n.map((v) => (v === null ? NaN : v));
    trace.x = tr.position_mm.map((v) => (v === null ? NaN : v));
    trace.phase = tr.phase.map((p) => tr.phase_names[p] || String(p));
    bench.tracePoints = trace.t.length;
    queueDraw();
  } catch (err) {
    if (err.status !== 404) showError(`the trace of ${testId}: ${err.message}`);
  }
}

// --- the state ----------------------------------------------------------------------------------------
let etaAt = null;

function runLabel(st) {
  if (st.live && st.paused) return ["paused", "paused"];
  if (st.live && st.pause_requested) return ["pausing", "pause requested: after this test"];
  if (st.live && st.run && st.run.aborted) return ["aborted", "aborting"];
  if (st.live) return ["live", "running"];
  if (st.run && st.run.aborted) return ["aborted", "finished: aborted"];
  return ["finished", st.writer_active ? "busy (no live view)" : "finished"];
}

function applyState(st) {
  bench.state = st;
  const c = st.counts;
  const cur = st.current;
  $("sample-counter").textContent = `${c.sample_number} of ${c.planned}`;
  $("test-id").textContent = cur ? cur.test_id : st.last_test ? st.last_test.test_id : "–";
  $("attempt").textContent = cur ? `attempt ${cur.attempt}` : "";
  if (!cur && st.live && st.paused) $("phase").textContent = "paused between tests";
  else if (!cur && !bench.lastFinished && st.last_test) {  // a finished campaign, as its file says
    $("phase").textContent = `${st.last_test.status}${st.last_test.status === "ok" ? "" : `: ${st.last_test.reason}`}`;
  }
  $("tally").textContent = `${c.ok} ok, ${c.failed} failed, ${c.pending} to do`;
  etaAt = st.eta_s === null ? null : { eta: st.eta_s, at: performance.now() };
  tickEta();
  const [cls, text] = runLabel(st);
  const badge = $("run-state");
  badge.className = `badge ${cls}`;
  badge.textContent = text;
  badge.dataset.state = cls;
  $("pause").disabled = !st.live || st.paused || st.pause_requested;
  $("resume").disabled = !st.live || !(st.paused || st.pause_requested);
  $("abort").disabled = !st.live;
  $("note").hidden = !st.note && !(st.damaged && st.damaged.length);
  $("note").textContent = [st.note, ...(st.damaged || []).map((d) => `${d.file}: ${d.reason}`)].filter(Boolean).join("\n");
  drawResults(st);
  drawPhoto(st);
  drawLog(st);
  queueDraw();
  if (cur && trace.testId !== cur.test_id) resetTrace(cur.test_id, "live, filtered force");
}

function tickEta() {
  if (!etaAt) { $("eta").textContent = "–"; return; }
  const left = etaAt.eta - (performance.now() - etaAt.at) / 1000;
  $("eta").textContent = duration(left);
}
setInterval(tickEta, 1000);

function drawResults(st) {
  const body = $("results").tBodies[0];
  body.replaceChildren();
  for (const s of st.samples) {
    const tr = document.createElement("tr");
    tr.className = s.status;
    tr.dataset.sample = s.sample_id;
    tr.dataset.status = s.status;
    const cells = [s.sample_id, fmt(s.diameter_mm, 2), fmt(s.thickness_mm, 2), s.status, null,
                   s.metric_per_mm === null ? "–" : s.metric_per_mm.toFixed(5), s.reason || ""];
    cells.forEach((text, i) => {
      const td = document.createElement("td");
      if (i === 4) {
        td.className = "tests";
        for (const t of s.tests) {
          const span = document.createElement("span");
          span.className = t.status;
          span.dataset.test = t.test_id;
          span.dataset.status = t.status;
          span.textContent = `${t.test_id} ${t.status}${t.interrupted ? " (interrupted)" : ""}`;
          span.title = t.reason;
          td.appendChild(span);
        }
      } else {
        td.textContent = text;
        if (i === 6) td.className = "reason";
      }
      tr.appendChild(td);
    });
    body.appendChild(tr);
  }
}

function drawPhoto(st) {
  const img = $("photo"), id = st.last_photo_test;
  if (!id) { img.hidden = true; $("photo-caption").textContent = "no photo yet"; return; }
  const url = `/campaigns/${encodeURIComponent(st.name)}/tests/${encodeURIComponent(id)}/overlay.png`;
  if (img.dataset.src !== url) {
    img.dataset.src = url;
    img.dataset.test = id;
    img.src = url;
  }
  img.hidden = false;
  $("photo-caption").textContent = `${id}: the photo with its measured centerline (red)`;
}

function drawLog(st) {
  const ol = $("log");
  ol.replaceChildren();
  for (const e of (st.log || []).slice().reverse()) {
    const li = document.createElement("li");
    const src = e.source || {};
    const who = src.address ? ` from ${src.address}${src.token ? " (token)" : ""}` : "";
    const what = e.event === "control_requested" ? `${e.action} asked${who}`
      : e.event === "control_applied" ? `${e.action} applied by the runner (${e.effect})` : e.event;
    li.textContent = `${(e.time || "").replace("T", " ").slice(0, 23)} ${what}${e.test_id ? ` during ${e.test_id}` : ""}`;
    ol.appendChild(li);
  }
}

// --- the event stream ---------------------------------------------------------------------------------
let source = null;
let lastBeat = 0;

function connect(name) {
  if (source) source.close();
  bench.ended = false;
  const es = new EventSource(`/bench/api/campaigns/${encodeURIComponent(name)}/events`);
  source = es;
  const on = (kind, fn) => es.addEventListener(kind, (ev) => {
    if (source !== es) return;
    bench.events[kind] = (bench.events[kind] || 0) + 1;
    let data = null;
    try { data = JSON.parse(ev.data); } catch { data = null; }
    fn(data);
  });
  on("state", (st) => {
    const first = !bench.state || bench.state.name !== st.name;
    applyState(st);
    if (!st.live && st.last_test && (first || trace.testId !== st.last_test.test_id || !trace.t.length)) {
      loadStoredTrace(st.name, st.last_test.test_id);
    }
    bench.ready = true;
  });
  on("sample_started", (line) => {
    resetTrace(line.test_id, "live, filtered force");
    $("test-id").textContent = line.test_id;
    $("attempt").textContent = `attempt ${line.attempt}`;
  });
  on("points", addPoints);
  on("sample_finished", (line) => {
    // the procedure's last events say where the vise went after the test (it samples no more by then)
    const events = (line.events || []).map((e) => e[1]);
    const retract = events.map((e) => /retracted to (-?[\d.]+) mm/.exec(e)).filter(Boolean).pop();
    $("phase").textContent = `${line.status}${line.status === "ok" ? "" : `: ${line.reason}`}`
      + (retract ? `; retracted to ${retract[1]} mm` : "");
    if (retract) $("position-now").textContent = `${(+retract[1]).toFixed(3)} mm (retracted)`;
    bench.lastFinished = line;
  });
  on("reset", () => resetTrace(null, ""));
  on("heartbeat", () => { lastBeat = performance.now(); });
  on("end", () => { bench.ended = true; es.close(); setLink("finished", false); });
  es.onopen = () => { lastBeat = performance.now(); setLink("connected", false); };
  es.onerror = () => {
    if (bench.ended || source !== es) return;
    setLink(es.readyState === EventSource.CLOSED ? "lost" : "reconnecting…", true);
    if (es.readyState === EventSource.CLOSED) {
      api("GET", `/bench/api/campaigns/${encodeURIComponent(name)}/state`)
        .then(applyState).catch((err) => showError(`campaign ${name}: ${err.message}`));
    }
  };
}

function setLink(text, bad) {
  const l = $("link");
  l.textContent = text;
  l.classList.toggle("lost", bad);
}

setInterval(() => {
  if (source && !bench.ended && source.readyState === EventSource.OPEN && performance.now() - lastBeat > 3500) {
    setLink("no heartbeat", true);
  }
}, 1000);

// --- controls -----------------------------------------------------------------------------------------
async function control(action) {
  const name = bench.campaign;
  if (action === "abort" && !window.confirm(`Abort the test in flight of ${name}? The vise retracts and the run ends `
                                            + "(run the same command again to resume).")) return;
  try {
    await api("POST", `/bench/api/campaigns/${encodeURIComponent(name)}/control`, { action });
    const badge = $("run-state");
    badge.textContent = `${action} sent…`;
  } catch (err) {
    showError(`${action}: ${err.message}`);
  }
}

// --- start --------------------------------------------------------------------------------------------
async function choose(name) {
  bench.campaign = name;
  bench.state = null;
  bench.lastFinished = null;
  bench.ready = false;
  resetTrace(null, "");
  const url = new URL(location.href);
  url.searchParams.set("campaign", name);
  history.replaceState(null, "", url);
  connect(name);
}

async function main() {
  $("error-close").onclick = () => { $("error").hidden = true; };
  for (const a of ["pause", "resume", "abort"]) $(a).onclick = () => control(a);
  window.addEventListener("resize", queueDraw);
  let list;
  try {
    list = await api("GET", "/bench/api/campaigns");
  } catch (err) {
    showError(`the campaigns: ${err.message}`);
    $("run-state").textContent = "no campaigns";
    return;
  }
  const select = $("campaign");
  for (const c of list) {
    const opt = document.createElement("option");
    opt.value = c.name;
    opt.textContent = `${c.name}${c.live ? " (live)" : ""} – ${c.n_ok}/${c.n_planned} ok`;
    select.appendChild(opt);
  }
  const asked = new URLSearchParams(location.search).get("campaign");
  const pick = (asked && list.find((c) => c.name === asked)) || list.find((c) => c.live) || list[0];
  if (asked && !list.find((c) => c.name === asked)) showError(`no campaign ${asked} in the data folder`);
  if (!pick) {
    $("run-state").textContent = "no campaigns";
    bench.ready = true;
    drawCharts();
    return;
  }
  select.value = pick.name;
  select.onchange = () => choose(select.value);
  choose(pick.name);
}

main();
