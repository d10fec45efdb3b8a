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
  const busy = Object.keys(sys.in_flight || {}).length;
  renderButtons();
  const stages = {};
  Object.values(sys.in_flight || {}).forEach((s) => { stages[s] = (stages[s] || 0) + 1; });
  $("cur-stage").textContent = busy ? Object.entries(stages).map(([s, n]) => `${n} ${s}`).join(" · ") : "";
  const conds = sys.conditions || [];
  $("conditions").hidden = conds.length === 0 && sys.state !== "Halted";
  $("cond-list").innerHTML = conds.length ? conds.map((c) =>
    `<li><b>${esc(c.device || "station")}</b> · ${esc(c.text)} <span class="small">(${esc(c.code)}, since ${fmtTime(c.since)})</span></li>`).join("")
    : `<li>Station halted — reset to resume</li>`;
}

const BUTTONS = { "btn-single": "run_job", "btn-cont": "start_continuous", "btn-stop": "stop_continuous",
  "btn-halt": "halt", "btn-reset": "reset" };

/** Why `action` cannot be done now (a disabled button's tooltip), or "" when it can. */
export function whyNot(action) {
  const sys = store.get("system");
  if (!sys) return "waiting for the station's state";
  const allowed = new Set(sys.allowed_actions || []);
  const sum = store.currentRecipe();
  const st = sys.state;
  if (action === "run_job" || action === "start_continuous") {
    if (!sum) return "no recipe selected (pick one in the top bar)";
    if (!sum.is_prepared) {
      return (sum.prepare || {}).state === "preparing" ? `recipe ${sum.id} is being prepared — wait for it`
        : `recipe ${sum.id} is not prepared: teach/prepare it first (Teach tab → Prepare recipe)`;
    }
  }
  if (allowed.has(action)) return "";
  if (st === "Preoperational") return "the station is starting up (devices, kernels) — wait for Initialized";
  if (st === "Error") return "the station is in Error: clear the fault, then Reset";
  if (st === "Halted") return "the station is halted: Reset first";
  if (action === "stop_continuous") return "not running continuously";
  if (action === "reset") return `nothing to reset (station ${st})`;
  if (action === "start_continuous" && st === "ContinuousExecution") return "already running continuously";
  return `not allowed while the station is ${st}`;
}

/** Enable the run controls from the system state and the selected recipe; a disabled one
    says why in its tooltip (the role lock's tooltip, set in app.js, comes first). */
export function renderButtons() {
  for (const [id, action] of Object.entries(BUTTONS)) {
    const b = $(id), why = whyNot(action);
    b.disabled = !!why;
    if (!b.classList.contains("locked")) b.title = why ? `Disabled: ${why}` : "";
  }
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
  store.subscribe(["recipes", "recipe"], () => { if (store.get("system")) renderButtons(); });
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
