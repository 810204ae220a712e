// The studio's REST and WebSocket client: every URL is relative to the server root.  With a token, the
// server's cookie (set by GET /studio?token=T) rides along on same-origin requests and the socket; a token
// the page knows (?token= or #token= in its URL) is sent as well (Bearer header, ?token= on the socket).

function pageToken() {
  const q = new URLSearchParams(location.search).get("token");
  if (q) return q;
  const h = new URLSearchParams(location.hash.replace(/^#/, "")).get("token");
  return h || null;
}

export const token = pageToken();

export class ApiError extends Error {
  constructor(status, detail, body, what) {
    super(`${what}: ${status ? `HTTP ${status}: ` : ""}${detail}`);
    this.status = status;
    this.detail = detail;
    this.body = body;
  }
}

function headers(extra = {}) {
  const h = { ...extra };
  if (token) h.Authorization = `Bearer ${token}`;
  return h;
}

function describeDetail(body, fallback) {
  if (body == null) return fallback;
  const d = body.detail;
  if (typeof d === "string") return d;
  // an HTTPException whose detail is itself {detail, problems, ...}
  if (d && typeof d === "object" && !Array.isArray(d) && typeof d.detail === "string") return d.detail;
  if (Array.isArray(d)) {
    // FastAPI validation errors: [{loc, msg, type}]
    return d.map((e) => (e && e.msg ? `${(e.loc || []).join(".")}: ${e.msg}` : JSON.stringify(e))).join("; ");
  }
  if (d !== undefined) return JSON.stringify(d);
  return fallback;
}

/**
 * request(method, path, {json, body, contentType, as: "json"|"arraybuffer"|"text"|"blob"}) -> the answer.
 * Non-2xx answers throw ApiError with the server's detail (and the parsed body, e.g. problems).
 */
export async function request(method, path, { json, body, contentType, as = "json", what } = {}) {
  const label = what || `${method} ${path}`;
  const init = { method, headers: headers(), credentials: "same-origin" };
  if (json !== undefined) {
    init.body = JSON.stringify(json);
    init.headers["Content-Type"] = "application/json";
  } else if (body !== undefined) {
    init.body = body;
    init.headers["Content-Type"] = contentType || "application/octet-stream";
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    throw new ApiError(0, `the server did not answer (${e.message})`, null, label);
  }
  if (!res.ok) {
    const text = await res.text().catch(() => "");
    let parsed = null;
    try { parsed = JSON.parse(text); } catch { /* not JSON */ }
    throw new ApiError(res.status, describeDetail(parsed, text.slice(0, 300) || res.statusText), parsed, label);
  }
  if (as === "arraybuffer") return res.arrayBuffer();
  if (as === "text") return res.text();
  if (as === "blob") return res.blob();
  if (res.status === 204) return null;
  const text = await res.text();
  if (!text) return null;
  try { return JSON.parse(text); } catch (e) {
    throw new ApiError(res.status, `the answer is not JSON (${e.message})`, null, label);
  }
}

export const api = {
  get: (p, o) => request("GET", p, o),
  post: (p, json, o = {}) => request("POST", p, { json, ...o }),
  del: (p, o) => request("DELETE", p, o),
};

export const enc = encodeURIComponent;

/**
 * Polls GET /studio/api/jobs/{jid} every `intervalMs` until the job is done, failed or cancelled.
 * onProgress(job) after each poll.  Resolves with the final job; `cancel()` on the returned handle sends
 * DELETE and the promise then resolves with the cancelled job.
 */
export function pollJob(jid, onProgress, intervalMs = 200) {
  let stopped = false;
  let cancelling = null;
  const handle = {};
  handle.promise = (async () => {
    for (;;) {
      const job = await api.get(`/studio/api/jobs/${enc(jid)}`);
      if (onProgress) onProgress(job);
      if (["done", "failed", "cancelled"].includes(job.state)) return job;
      if (stopped) return job;
      await new Promise((r) => setTimeout(r, intervalMs));
    }
  })();
  handle.cancel = async () => {
    if (!cancelling) cancelling = api.del(`/studio/api/jobs/${enc(jid)}`);
    return cancelling;
  };
  handle.stop = () => { stopped = true; };
  return handle;
}

// ws:// or wss:// to path on this server, with ?token= when the page knows one
export function socketUrl(path) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const u = new URL(path, location.href);
  u.protocol = proto;
  if (token) u.searchParams.set("token", token);
  return u.toString();
}
