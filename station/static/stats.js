/* The counters (parts, OK, NOK, errors, yield) and the cycle-time trend of the last 60
   completed parts, from GET /api/v1/dashboard/stats. */
import { api } from "./api.js";
import { drawTrend, fmtSeconds } from "./chart.js";
import { $ } from "./ui.js";

export async function refreshStats() {
  let s;
  try { s = await api("GET", "/api/v1/dashboard/stats?window=60"); } catch (_) { return; }
  $("c-parts").textContent = s.parts;
  $("c-ok").textContent = s.ok;
  $("c-nok").textContent = s.nok;
  $("c-err").textContent = s.errors;
  $("c-yield").textContent = s.yield === null ? "—" : (100 * s.yield).toFixed(1) + "%";
  $("ct-min").textContent = fmtSeconds(s.cycle_s.min);
  $("ct-mean").textContent = fmtSeconds(s.cycle_s.mean);
  $("ct-max").textContent = fmtSeconds(s.cycle_s.max);
  drawTrend($("ct-chart"), s.trend.map((p) => ({
    y: p.cycle_s, cls: p.verdict,
    title: `${p.part_id}: ${fmtSeconds(p.cycle_s)} acquisition → result, ${fmtSeconds(p.total_s)} trigger → result (${p.verdict})`,
  })), { label: "acquisition → result" });
}
