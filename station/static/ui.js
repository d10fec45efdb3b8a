/* Small DOM and formatting helpers shared by every panel, and the toasts that report a
   refused or failed call (message, then the station's hint). */

export const $ = (id) => document.getElementById(id);

export const fmtTime = (t) => t ? new Date(t * 1000).toLocaleTimeString([], { hour12: false }) : "—";
export const num = (v, d) => (v === null || v === undefined || !isFinite(v)) ? "—" : Number(v).toFixed(d);
export const esc = (s) => String(s == null ? "" : s).replace(/[&<>"']/g, (c) =>
  ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));

export function toast(msg, kind, hint) {
  const t = document.createElement("div");
  t.className = "toast " + (kind || "");
  t.innerHTML = "<b></b><span></span>";
  t.firstChild.textContent = msg;
  t.lastChild.textContent = hint || "";
  $("toasts").appendChild(t);
  setTimeout(() => t.remove(), kind === "info" ? 3500 : 8000);
}

/** Toast a failed call ("what: status — message", hint below); returns the message. */
export function failed(err, what) {
  const msg = (what ? what + ": " : "") + (err.status ? `${err.status} — ` : "") + err.message;
  toast(msg, "", err.hint);
  return msg;
}

/** Run fn; a failure is toasted and gives undefined. */
export async function act(what, fn) {
  try { return await fn(); } catch (err) { failed(err, what); return undefined; }
}
