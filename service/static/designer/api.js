// Talking to the service: the bearer key (this tab's session storage only), problem+json
// errors and the timings each answer carries.

const KEY = "gabortex.apiKey";

export function apiKey() {
  return sessionStorage.getItem(KEY) || "";
}

export function setApiKey(key) {
  if (key) sessionStorage.setItem(KEY, key);
  else sessionStorage.removeItem(KEY);
}

// An answer the service refused: its status and RFC 9457 body (`field`, `errors`).
export class ProblemError extends Error {
  constructor(status, problem) {
    super(problem.detail || problem.title || `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
  }

  // [{field, message}] from `errors`, else the body's own `field` and detail
  get fieldErrors() {
    const p = this.problem;
    if (Array.isArray(p.errors) && p.errors.length) return p.errors;
    return [{ field: p.field ?? null, message: this.message }];
  }
}

// The server's own timings: Server-Timing (app time) and X-Gabortex-Timings (stages).
export function timingsOf(response, elapsedMs) {
  const out = { round_trip_ms: Math.round(elapsedMs) };
  const st = response.headers.get("server-timing");
  const m = st && /app;dur=([\d.]+)/.exec(st);
  if (m) out.server_ms = Number(m[1]);
  const stages = response.headers.get("x-gabortex-timings");
  if (stages) {
    try {
      out.stages = JSON.parse(stages);
    } catch {
      out.stages = null;
    }
  }
  return out;
}

// One request: JSON or FormData body, bearer key when set; resolves to {response, timings}
// or throws ProblemError (problem+json or any non-2xx) / AbortError. `keepalive`: the
// request outlives the page (a delete sent as it closes).
export async function call(path, { body, method = "POST", signal, accept, keepalive } = {}) {
  const headers = {};
  const key = apiKey();
  if (key) headers.authorization = `Bearer ${key}`;
  if (accept) headers.accept = accept;
  let payload = body;
  if (body !== undefined && !(body instanceof FormData)) {
    headers["content-type"] = "application/json";
    payload = JSON.stringify(body);
  }
  const start = performance.now();
  const response = await fetch(path, { method, headers, body: payload, signal, keepalive });
  const timings = timingsOf(response, performance.now() - start);
  if (!response.ok) {
    let problem = { status: response.status, title: response.statusText };
    const type = response.headers.get("content-type") || "";
    if (type.includes("json")) problem = await response.json();
    else problem.detail = (await response.text()).slice(0, 300) || response.statusText;
    const err = new ProblemError(response.status, problem);
    err.timings = timings;
    throw err;
  }
  return { response, timings };
}

export async function getJSON(path) {
  const { response } = await call(path, { method: "GET" });
  return response.json();
}
