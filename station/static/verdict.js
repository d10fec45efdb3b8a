/* The verdict banner: OK / NOK / FAILED with the reason, the part, the recipe, the cycle
   time and the pose; the busy state while a part is inspected; acknowledging a NOK.

   showResult(r) puts a result on screen: it writes `shown` to the store (the filmstrip
   marks its thumbnail), fills the banner, and has the viewer show the defects and the
   image. In continuous mode results come faster than a screen is read, so showLatest()
   fetches one at a time and skips to the newest, never queueing a backlog of images. */
import { api } from "./api.js";
import { fmtSeconds } from "./chart.js";
import * as store from "./state.js";
import { showOptics } from "./optics.js";
import { $, act, fmtTime, num } from "./ui.js";
import { showDefects, showImage } from "./viewer.js";

export function setBusy(pid, stage) {
  if (!store.get("live")) return;
  const v = $("verdict");
  v.className = "verdict v-busy";
  $("verdict-word").textContent = "…";
  $("verdict-reason").textContent = `Inspecting ${pid}`;
  $("verdict-pose").textContent = "";
  $("verdict-meta").textContent = stage || "";
  $("ack").hidden = true; $("ack-info").textContent = "";
}

export async function showResult(r) {
  store.set({ shown: r });
  const c = r.content || {};
  const v = $("verdict");
  const verdict = c.verdict;
  if (verdict === "OK" || verdict === "NOK") {
    v.className = "verdict v-" + verdict;
    $("verdict-word").textContent = verdict;
    $("verdict-reason").textContent = c.reason || (verdict === "OK" ? "Within tolerance" : "");
  } else if (r.result_state === "Processing") {
    v.className = "verdict v-busy";
    $("verdict-word").textContent = "…";
    $("verdict-reason").textContent = "Processing";
  } else {
    v.className = "verdict v-fail";
    $("verdict-word").textContent = (r.result_state || "—").toUpperCase();
    $("verdict-reason").textContent = c.reason || "";
  }
  void v.offsetWidth; v.classList.add("flash");
  const total = r.finished_at ? r.finished_at - r.created_at : null;
  $("verdict-meta").textContent =
    `${r.part_id} · ${r.recipe_id} v${r.recipe_version} · ${fmtTime(r.finished_at || r.created_at)}` +
    (total !== null ? ` · cycle ${fmtSeconds(total)}` : "") + ` · job ${r.job_id.slice(0, 8)}`;
  // The part's placement relative to the taught reference (registered recipes).
  const pose = c.pose;
  $("verdict-pose").textContent = pose && pose.shift_mm ?
    `pose: shift (${num(pose.shift_mm[0], 2)}, ${num(pose.shift_mm[1], 2)}) mm · rotation ${num(pose.rotation_deg, 1)}°` : "";
  // Station health: an acquisition noisier than at teach time widened the variation model.
  const noise = c.acquisition_noise;
  if (noise && noise.warning) {
    const line = $("verdict-pose").textContent;
    $("verdict-pose").textContent = (line ? line + " · " : "") + `⚠ ${noise.warning}`;
  }
  // A degraded acquisition: the measurement, not the part, was bad (the reason says which).
  const quality = c.acquisition_quality;
  if (quality && quality.degraded) {
    const line = $("verdict-pose").textContent;
    $("verdict-pose").textContent = (line ? line + " · " : "") + "⚠ acquisition degraded — not a defect reject";
  }
  if ($("cur-part").textContent === "—") $("cur-part").textContent = r.part_id;
  $("ack").hidden = !(verdict === "NOK" || r.result_state === "Failed") || !!r.acknowledged_at;
  $("ack-info").textContent = r.acknowledged_at ? `acknowledged ${fmtTime(r.acknowledged_at)} by ${r.acknowledged_by}` : "";
  showDefects(c);
  showOptics(r);
  await showImage(r);
}

let wantJob = null, fetching = false;
/** Show the result of `jobId` unless a newer one is asked for meanwhile. */
export async function showLatest(jobId) {
  wantJob = jobId;
  if (fetching) return;
  fetching = true;
  try {
    while (wantJob) {
      const id = wantJob; wantJob = null;
      try {
        const r = await api("GET", `/api/v1/results/${id}`);
        if (store.get("live")) await showResult(r);
      } catch (_) { /* the next poll shows it */ }
    }
  } finally { fetching = false; }
}

export function init() {
  $("ack").addEventListener("click", async () => {
    const shown = store.get("shown");
    if (!shown) return;
    const r = await act("acknowledge", () => api("POST", `/api/v1/results/${shown.job_id}/acknowledge`));
    if (r) { store.set({ shown: r }); $("ack").hidden = true; $("ack-info").textContent = `acknowledged by ${r.acknowledged_by}`; }
  });
}
