/* The Events tab: a log of the station's events, newest first, at most MAX_LOG rows —
   the recent history at start-up, then each event of the live stream. */
import { api } from "./api.js";
import { $, esc, fmtTime } from "./ui.js";

const MAX_LOG = 200;

function summary(e) {
  const d = e.data || {};
  switch (e.type) {
    case "StateChanged": return `${d.old} → ${d.new}${d.reason ? " (" + d.reason + ")" : ""}`;
    case "ResultReady": return `${d.part_id}: ${d.verdict || d.result_state}${d.reason ? " — " + d.reason : ""}`;
    case "AcquisitionDone": return `${d.part_id} acquired (${d.recipe_id})`;
    case "RecipePrepareProgress": return `${d.recipe_id}: ${d.text} (${d.done}/${d.total})`;
    case "RecipePrepared": return `${d.recipe_id} v${d.version} prepared`;
    case "RecipePrepareFailed": return `${d.recipe_id}: ${d.error}`;
    case "ConditionRaised": return `${d.device}: ${d.text} (${d.code})`;
    case "PartPlaced": return `scene ${d.scene}`;
    case "LfgCalibrationProgress": return `${d.text} (${d.done}/${d.total})`;
    case "LfgCalibrated": return `${d.usable_lenses} lenses usable`;
    case "LfgCalibrationFailed": return d.error;
    case "TeachPartRequested": return `place ${d.what}`;
    default: return JSON.stringify(d);
  }
}

export function logEvent(e) {
  const tr = document.createElement("tr");
  tr.className = "ev-" + e.type + (e.type === "ResultReady" && e.data.verdict ? "-" + e.data.verdict : "");
  tr.innerHTML = `<td>${fmtTime(e.ts)}</td><td>${esc(e.type)}</td><td>${esc(summary(e))}</td>`;
  const tb = $("events");
  tb.insertBefore(tr, tb.firstChild);
  while (tb.children.length > MAX_LOG) tb.removeChild(tb.lastChild);
}

/** Fill the log from the station's recent events; the id of the newest, or null. */
export async function loadHistory() {
  let h;
  try { h = await api("GET", "/api/v1/events/recent"); } catch (_) { return null; }
  $("events").innerHTML = "";
  h.items.slice(-MAX_LOG).forEach(logEvent);
  return h.items.length ? h.items[h.items.length - 1].id : null;
}
