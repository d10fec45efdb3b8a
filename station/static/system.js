/* The station's system state (OPC 40100) and the run controls: the state chip, the part
   in the machine, the active conditions, and the buttons that start, stop, halt and reset.

   Design choice: refreshSystem() only writes the store; what the system state means for
   a panel is that panel's subscriber (here the top bar and the controls, elsewhere the
   teach wizard's Prepare button and the simulator's part on the bench). */
import { api } from "./api.js";
import * as store from "./state.js";
import { $, act, esc, fmtTime, toast } from "./ui.js";
import { setBusy, showResult } from "./verdict.js";

export async function refreshSystem() {
  if (!store.get("token")) return;
  let sys;
  try { sys = await api("GET", "/api/v1/system"); } catch (_) { return; }
  store.set({ system: sys });
}

function render({ system: sys }) {
  const st = $("state");
  st.textContent = sys.state;
  st.className = "state st-" + sys.state;
  const allowed = new Set(sys.allowed_actions || []);
  const busy = Object.keys(sys.in_flight || {}).length;
  $("btn-single").disabled = !allowed.has("run_job");
  $("btn-cont").disabled = !allowed.has("start_continuous");
  $("btn-stop").disabled = !allowed.has("stop_continuous");
  $("btn-halt").disabled = !allowed.has("halt");
  $("btn-reset").disabled = !allowed.has("reset");
  const stages = {};
  Object.values(sys.in_flight || {}).forEach((s) => { stages[s] = (stages[s] || 0) + 1; });
  $("cur-stage").textContent = busy ? Object.entries(stages).map(([s, n]) => `${n} ${s}`).join(" · ") : "";
  const conds = sys.conditions || [];
  $("conditions").hidden = conds.length === 0 && sys.state !== "Halted";
  $("cond-list").innerHTML = conds.length ? conds.map((c) =>
    `<li><b>${esc(c.device || "station")}</b> · ${esc(c.text)} <span class="small">(${esc(c.code)}, since ${fmtTime(c.since)})</span></li>`).join("")
    : `<li>Station halted — reset to resume</li>`;
}

/** POST (toasting a refusal), then refresh the system state; the answer or undefined. */
export async function post(path, body, what) {
  const r = await act(what, () => api("POST", path, body));
  await refreshSystem();
  return r;
}

function partId() {
  const v = $("part-id").value.trim();
  if (v) return v;
  const d = new Date(), p = (n) => String(n).padStart(2, "0");
  return `P-${d.getFullYear()}${p(d.getMonth() + 1)}${p(d.getDate())}-${p(d.getHours())}${p(d.getMinutes())}${p(d.getSeconds())}`;
}

/** Inspect one part (the typed part id, or one from the clock) with the selected recipe. */
export async function inspectOne() {
  const recipe = store.get("recipe");
  if (!recipe) { toast("Select a recipe first"); return; }
  const pid = partId();
  const before = store.get("shown");
  // Busy first: the result can arrive (over the stream) before the POST has answered.
  store.set({ live: true });
  $("cur-part").textContent = pid;
  setBusy(pid, "queued");
  const r = await post("/api/v1/jobs", { part_id: pid, recipe_id: recipe }, "start inspection");
  if (!r && before && store.get("shown") === before) showResult(before);
}

export function init() {
  store.subscribe("system", render);
  $("btn-single").addEventListener("click", inspectOne);
  // A barcode scanner types the part id and Enter: inspect it.
  $("part-id").addEventListener("keydown", (e) => {
    if (e.key === "Enter" && !$("btn-single").disabled) { e.preventDefault(); inspectOne(); }
  });
  $("btn-cont").addEventListener("click", () => {
    const recipe = store.get("recipe");
    if (!recipe) { toast("Select a recipe first"); return; }
    store.set({ live: true });
    post("/api/v1/system/continuous", { recipe_id: recipe, part_prefix: $("part-id").value.trim() || "cont" },
      "start continuous");
  });
  $("btn-stop").addEventListener("click", () => act("stop", async () => {
    await api("DELETE", "/api/v1/system/continuous"); await refreshSystem();
  }));
  $("btn-halt").addEventListener("click", () => post("/api/v1/system/halt", undefined, "halt"));
  $("btn-reset").addEventListener("click", () => post("/api/v1/system/reset", undefined, "reset"));
  $("cond-reset").addEventListener("click", () => post("/api/v1/system/reset", undefined, "reset"));
}
