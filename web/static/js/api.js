// The REST API client: bearer token in sessionStorage, errors as ApiError carrying the server's `detail`
// sentence, a 401 handed to the app (which returns to #/login), file downloads and the SSE live stream.

const BASE = "/api/v1";
const TOKEN_KEY = "genu.token";
const USER_KEY = "genu.user";

export class ApiError extends Error {
  constructor(status, detail) {
    super(detail);
    this.status = status;
    this.detail = detail;
  }
}

let unauthorized = () => {};

/** The app's reaction to a 401 (token expired or revoked): called with the server's sentence. */
export function onUnauthorized(fn) {
  unauthorized = fn;
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

/** The logged-in account ({id, name, role}) or null. */
export function currentUser() {
  const raw = sessionStorage.getItem(USER_KEY);
  return raw ? JSON.parse(raw) : null;
}

export function clearSession() {
  sessionStorage.removeItem(TOKEN_KEY);
  sessionStorage.removeItem(USER_KEY);
}

/** FastAPI answers `{"detail": "sentence"}` or, for a 422, `{"detail": [{"msg": ...}, ...]}`. */
function detailOf(body, status) {
  const d = body && body.detail;
  if (typeof d === "string" && d) return d;
  if (Array.isArray(d) && d.length) return String(d[0].msg || d[0]);
  return `the server answered HTTP ${status}`;
}

async function readDetail(res) {
  try {
    return detailOf(await res.json(), res.status);
  } catch {
    return `the server answered HTTP ${res.status} ${res.statusText}`.trim();
  }
}

function url(path, query) {
  const u = new URL(BASE + path, location.origin);
  for (const [k, v] of Object.entries(query || {})) {
    if (v !== undefined && v !== null && v !== "") u.searchParams.set(k, String(v));
  }
  return u.pathname + u.search;
}

async function send(method, path, { json, form, query, headers = {}, signal } = {}) {
  const hdrs = { ...headers };
  const tok = token();
  if (tok) hdrs.Authorization = `Bearer ${tok}`;
  let body;
  if (json !== undefined) {
    hdrs["Content-Type"] = "application/json";
    body = JSON.stringify(json);
  } else if (form !== undefined) {
    body = form;
  }
  let res;
  try {
    res = await fetch(url(path, query), { method, headers: hdrs, body, signal });
  } catch (exc) {
    if (exc.name === "AbortError") throw exc;
    throw new ApiError(0, "the clinic server cannot be reached (network error): check the connection and retry");
  }
  if (!res.ok) {
    const detail = await readDetail(res);
    if (res.status === 401 && path !== "/auth/login") unauthorized(detail);
    throw new ApiError(res.status, detail);
  }
  return res;
}

export async function request(method, path, options) {
  const res = await send(method, path, options);
  return res.status === 204 ? null : res.json();
}

export const get = (path, query, signal) => request("GET", path, { query, signal });
export const post = (path, json) => request("POST", path, { json });
export const patch = (path, json) => request("PATCH", path, { json });
export const del = (path) => request("DELETE", path);
export const postForm = (path, form) => request("POST", path, { form });

/** A session with its schedule, patient and profile: {session, schedule, patient, profile}. */
export async function sessionRecords(id) {
  const session = await get(`/sessions/${id}`);
  const schedule = await get(`/schedules/${session.schedule_id}`);
  const [patient, profile] = await Promise.all([
    get(`/patients/${schedule.patient_id}`),
    get(`/profiles/${schedule.profile_id}`),
  ]);
  return { session, schedule, patient, profile };
}

/** Log in with the OAuth2 password form; keeps the token and the account. */
export async function login(username, password) {
  const form = new URLSearchParams({ username, password });
  const tok = await request("POST", "/auth/login", { form });
  sessionStorage.setItem(TOKEN_KEY, tok.access_token);
  try {
    const me = await get("/auth/me");
    sessionStorage.setItem(USER_KEY, JSON.stringify({ id: me.id, name: me.name, role: me.role }));
    return me;
  } catch (exc) {
    clearSession();
    throw exc;
  }
}

function filenameOf(res, fallback) {
  const cd = res.headers.get("Content-Disposition") || "";
  const star = /filename\*=UTF-8''([^;]+)/i.exec(cd);
  if (star) return decodeURIComponent(star[1]);
  const plain = /filename="?([^";]+)"?/i.exec(cd);
  return plain ? plain[1] : fallback;
}

/** GET a file with the token and save it under the server's filename; returns that name. */
export async function download(path, query, fallback) {
  const res = await send("GET", path, { query });
  const blob = await res.blob();
  const name = filenameOf(res, fallback);
  const href = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = href;
  a.download = name;
  a.hidden = true;
  document.body.append(a);
  a.click();
  a.remove();
  // The click has queued the save: the object URL may go once the event loop has moved on.
  setTimeout(() => URL.revokeObjectURL(href), 1000);
  return name;
}

/**
 * Read a Server-Sent Events stream with fetch() (EventSource cannot send the Authorization header),
 * calling onMessage(parsed JSON) per `data:` event; resolves when the server closes the stream and
 * rejects with ApiError on an HTTP error. Abort it with `signal`.
 */
export async function stream(path, onMessage, signal) {
  const res = await send("GET", path, { headers: { Accept: "text/event-stream" }, signal });
  const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
  let buf = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buf += value.replace(/\r\n?/g, "\n");
    let cut;
    while ((cut = buf.indexOf("\n\n")) >= 0) {
      const block = buf.slice(0, cut);
      buf = buf.slice(cut + 2);
      const data = block
        .split("\n")
        .filter((ln) => ln.startsWith("data:"))
        .map((ln) => ln.slice(ln.startsWith("data: ") ? 6 : 5))
        .join("\n");
      if (data) onMessage(JSON.parse(data));
    }
  }
}
