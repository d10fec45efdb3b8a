/* The Devices tab: each device kind with its status, driver, identity and conditions,
   and the webhook outbox per endpoint (admins also see the latest dead letters). */
import { api } from "./api.js";
import * as store from "./state.js";
import { $, esc } from "./ui.js";

// An empty list or value says nothing (a camera with every feature has missing_features=[]).
const empty = (v) => v === null || v === undefined || v === "" || (Array.isArray(v) && !v.length);
// Numbers are a shape (2048×1536), names a list (TriggerSource, ExposureAuto).
const value = (v) => !Array.isArray(v) ? v : v.every((e) => typeof e === "number") ? v.join("×") : v.join(", ");

export async function refreshDevices() {
  if (!store.get("token")) return;
  let d;
  try { d = await api("GET", "/api/v1/dashboard/devices"); } catch (_) { return; }
  $("devices").innerHTML = d.items.map((x) => {
    const info = x.info ? Object.entries(x.info).filter(([, v]) => !empty(v)).map(([k, v]) => `${k}=${value(v)}`).join("  ") : "";
    const cond = x.conditions.map((c) => esc(c.text)).join("; ");
    return `<li class="${x.status}" data-kind="${esc(x.kind)}"><span class="dot"></span><span class="name">${esc(x.label)}</span>` +
      `<span class="st">${esc(x.status)}</span><span class="info">${esc(x.driver || "not part of this station")}${info ? " · " + esc(info) : ""}${cond ? "<br>" + cond : ""}</span></li>`;
  }).join("");
  refreshWebhooks();
}

async function refreshWebhooks() {
  let w;
  try { w = await api("GET", "/api/v1/webhooks"); } catch (_) { return; }
  const box = $("webhooks");
  box.hidden = !w.items.length;
  if (!w.items.length) return;
  let dead = [];
  if (store.get("role") === "admin" && w.items.some((x) => x.dead)) {
    try { dead = (await api("GET", "/api/v1/webhooks/deliveries?state=dead&limit=5")).items; } catch (_) { dead = []; }
  }
  box.innerHTML = "<b>Webhooks</b><ul>" + w.items.map((x) =>
    `<li data-endpoint="${esc(x.endpoint)}">${esc(x.endpoint)}: ${x.pending} pending · ${x.delivered} delivered · ` +
    `<span class="${x.dead ? "nok" : ""}" data-testid="webhook-dead">${x.dead} dead</span></li>`).join("") + "</ul>" +
    (dead.length ? "<div>Dead letters (latest): " + dead.map((d) =>
      `${esc(d.event_type)} ${esc(d.job_id || "")} → ${esc(d.last_error || "")} (${d.attempts}×)`).join("; ") + "</div>" : "");
}
