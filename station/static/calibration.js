/* The light-field generator's calibration card (Teach tab; shown only when the station
   has a camera and a generator and the selected recipe drives the generator): the last
   calibration, and a run with its progress. */
import { api } from "./api.js";
import * as store from "./state.js";
import { $, act, esc, num } from "./ui.js";

/** The card is for a station with a camera and a generator, and a selected recipe that
    uses the generator (not, e.g., a fusion recipe: camera and light controller only). */
function hasLfg() {
  const sys = store.get("system");
  const devs = (sys && sys.devices) || [];
  const sum = store.currentRecipe();
  return devs.includes("lfg") && devs.includes("camera") && !!sum && (sum.devices || []).includes("lfg");
}

export async function refreshCalibration() {
  $("lfg-cal").hidden = !hasLfg();
  if (!hasLfg()) return;
  let st;
  try { st = await api("GET", "/api/v1/calibration/lfg"); } catch (_) { return; }
  const c = st.calibration, p = st.progress || {};
  $("lfg-cal-summary").innerHTML = c
    ? `Calibrated ${esc(new Date(c.calibrated_at * 1000).toLocaleString())}: <b>${c.usable_lenses}</b> of ` +
      `${c.usable_lenses + c.unusable_lenses} lenses usable, pitch ${num(c.lens_pitch_px, 2)} px, ` +
      `rotation ${num(c.lens_rotation_deg, 3)}°, ${c.images} images`
    : "Not calibrated yet.";
  calibrationProgress(p);
}

/** Show a calibration's progress ({state: running|failed|done, done, total, text, error}). */
export function calibrationProgress(p) {
  const bar = $("lfg-cal-bar");
  bar.className = "bar";
  if (p.state === "running") {
    bar.style.width = Math.round(100 * Math.max(0.03, p.total ? p.done / p.total : 0)) + "%";
    $("lfg-cal-text").textContent = `${p.text || "running"} (${p.done || 0}/${p.total || "?"})`;
  } else if (p.state === "failed") {
    bar.classList.add("failed"); bar.style.width = "100%";
    $("lfg-cal-text").textContent = "Failed: " + (p.error || "");
  } else if (p.state === "done") {
    bar.classList.add("done"); bar.style.width = "100%";
    $("lfg-cal-text").textContent = "Done";
  } else {
    bar.style.width = "0"; $("lfg-cal-text").textContent = "";
  }
}

export function init() {
  let shown = null;
  store.subscribe(["recipes", "recipe"], () => {
    if (hasLfg() !== shown) { shown = hasLfg(); refreshCalibration(); }
  });
  $("lfg-cal-go").addEventListener("click", async () => {
    const r = await act("LFG calibration", () => api("POST", "/api/v1/calibration/lfg"));
    if (r) calibrationProgress(r.progress || {});
  });
}
