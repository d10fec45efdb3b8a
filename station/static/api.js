/* The station's REST API as the page calls it: every call carries the bearer token of the
   store; a 401 hands the page back to the login (through the handler the entry module
   registers, so this module needs nothing from the UI); errors become ApiError with the
   station's message, hint and code. Images come as cached object URLs, since an <img src>
   cannot send the token. */
import * as store from "./state.js";

export class ApiError extends Error {
  constructor(status, body) {
    const e = (body && body.error) || {};
    super(e.message || (body && body.detail) || `HTTP ${status}`);
    this.status = status; this.hint = e.hint || null; this.code = e.code || null;
  }
}

let unauthorized = () => {};
/** fn(message) runs when the station answers 401 (the token is unknown or revoked). */
export function onUnauthorized(fn) { unauthorized = fn; }

/** The Authorization header of the session. */
export function authHeaders() {
  return { Authorization: "Bearer " + store.get("token") };
}

export async function api(method, path, body) {
  const init = { method, headers: authHeaders() };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const res = await fetch(path, init);
  let data = null;
  const text = await res.text();
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = { detail: text }; }
  if (res.status === 401) unauthorized((data && data.error && data.error.message) || "Please log in");
  if (!res.ok) throw new ApiError(res.status, data);
  return data;
}

// The promise is cached, so the filmstrip and the viewer share one download.
const blobs = new Map();

/** An authenticated image as an object URL (cached; memory bounded on a shift-long session). */
export function blobUrl(path) {
  if (blobs.has(path)) return blobs.get(path);
  const p = (async () => {
    const res = await fetch(path, { headers: authHeaders() });
    if (!res.ok) throw new ApiError(res.status, null);
    return URL.createObjectURL(await res.blob());
  })();
  blobs.set(path, p);
  p.catch(() => blobs.delete(path));
  if (blobs.size > 120) {
    const [old, u] = blobs.entries().next().value;
    blobs.delete(old);
    u.then((url) => URL.revokeObjectURL(url), () => {});
  }
  return p;
}
