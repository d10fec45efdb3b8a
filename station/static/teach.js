/* The Teach tab's wizard: 1 the recipe, 2 how it is taught (reference part, N good parts,
   the simulator's lot, threshold strategy, k, per pixel; saved as a new version),
   3 prepare (progress over the event stream; the station may ask for a part to be
   placed), 4 verify with a test part.

   Follows the store: the form is filled from `recipeDoc` (the selected recipe in full),
   the progress from the selected recipe's summary, the Prepare button from `system`. */
import { forBench, onCurrentRecipe, refreshRecipes, saveRecipe } from "./recipes.js";
import * as store from "./state.js";
import { $, esc, fmtTime } from "./ui.js";
import { inspectOne, post } from "./system.js";

function fillForm({ recipeDoc: r }) {
  const sum = store.currentRecipe();
  if (!r || !sum) { $("teach-recipe").textContent = "No recipe selected"; return; }
  $("teach-recipe").innerHTML =
    `<b>${esc(r.id)}</b> v${r.version} · method <b>${esc(r.method)}</b><br>` +
    `${esc(r.description || "")}<br>` +
    (sum.needs_teach ? "This recipe needs teaching before parts are judged." : "This method needs no reference; preparing records the set-up.");
  const refSel = $("teach-ref");
  const names = store.get("scenes").map((s) => s.name);
  const ref = (r.teach && r.teach.reference) || "";
  if (ref && !names.includes(ref)) names.unshift(ref);
  refSel.innerHTML = `<option value="">— none —</option>` + names.map((n) => `<option>${esc(n)}</option>`).join("");
  refSel.value = ref;
  $("teach-n").value = (r.teach && r.teach.n_parts) || (ref ? 0 : ((r.teach && r.teach.parts) || []).length);
  // fusion-snr also learns from a signal sample (a part with artificial defects, 6.3.2.2)
  const signal = (r.teach && r.teach.signal_sample) || "";
  document.querySelectorAll(".signal-only").forEach((el) => { el.hidden = r.method !== "fusion-snr"; });
  const sigNames = signal && !names.includes(signal) ? [signal, ...names] : names;
  $("teach-signal").innerHTML = `<option value="">— none —</option>` + sigNames.map((n) => `<option>${esc(n)}</option>`).join("");
  $("teach-signal").value = signal;
  const parts = (r.teach && r.teach.parts) || [];
  $("teach-lot").checked = parts.length === 0 || parts.every((p) => p.startsWith(ref + "#"));
  $("teach-strategy").value = (r.threshold && r.threshold.strategy) || "mad";
  $("teach-k").value = (r.threshold && r.threshold.k) || 8;
  // A taught statistic is per pixel unless the recipe says otherwise.
  $("teach-perpixel").checked = r.threshold && r.threshold.strategy === "sigma" ? !!r.threshold.per_pixel : true;
  renderProgress(sum);
}

function renderProgress(sum) {
  if (!sum) return;
  const p = sum.prepare || {};
  const st = p.state || "idle";
  const steps = [$("step-1"), $("step-2"), $("step-3"), $("step-4")];
  steps.forEach((s) => s.classList.remove("done", "active", "failed"));
  steps[0].classList.add("done");
  steps[1].classList.add("done");
  const bar = $("teach-bar");
  bar.className = "bar";
  if (st === "preparing") {
    steps[2].classList.add("active");
    const frac = p.total ? p.done / p.total : 0.05;
    bar.style.width = Math.round(100 * Math.max(0.05, frac)) + "%";
    $("teach-text").textContent = `${p.text || "preparing"} (${p.done || 0}/${p.total || "?"})`;
  } else if (st === "failed") {
    steps[2].classList.add("failed");
    bar.classList.add("failed"); bar.style.width = "100%";
    $("teach-text").textContent = "Failed: " + (p.error || "");
  } else if (sum.is_prepared) {
    steps[2].classList.add("done"); steps[3].classList.add("active");
    bar.classList.add("done"); bar.style.width = "100%";
    // The taught lot's promise (issue 29): false rejects per 1000 good parts, and the
    // lot the recipe needs for its target.
    const fr = sum.false_reject;
    $("teach-text").textContent = "Prepared" + (p.prepared_at ? " at " + fmtTime(p.prepared_at) : "") +
      (fr ? ` · expected ${fr.expected_false_rejects_per_1000} false rejects per 1000 parts` +
        ` (${fr.n_parts} good parts taught; ${fr.min_teach_parts ?? "over 1000"} needed for ${fr.target_rate})` : "");
  } else {
    steps[2].classList.add("active");
    bar.style.width = "0";
    $("teach-text").textContent = "Not prepared yet";
  }
  $("teach-done").textContent = sum.is_prepared ? "Ready to inspect. " : "Prepare first. ";
  $("teach-verify").disabled = !sum.is_prepared;
  if (st !== "preparing") $("teach-ask").hidden = true;
}

/** The station asks for a part to be placed while it teaches (TeachPartRequested). */
export function askForPart(what) {
  $("teach-ask").hidden = false;
  $("teach-ask-text").textContent = `Place ${what}, then continue. `;
}

async function saveSettings() {
  const r = store.get("recipeDoc");
  if (!r) return;
  const body = JSON.parse($("recipe-json").value || "{}");
  const ref = $("teach-ref").value || null;
  const n = parseInt($("teach-n").value || "0", 10);
  // In simulation, statistics from N different parts of the lot (not N scans of one part).
  const lot = store.get("mode") === "simulator" && $("teach-lot").checked && ref && n > 0;
  // a recipe that names its good parts without a reference (the fusion methods) keeps them
  const named = !ref && body.teach && body.teach.parts && body.teach.parts.length ? body.teach.parts : [];
  body.teach = { ...(body.teach || {}), reference: ref, n_parts: n,
    parts: lot ? Array.from({ length: n }, (_, i) => `${ref}#${i + 1}`) : named };
  if (r.method === "fusion-snr") body.teach.signal_sample = $("teach-signal").value || null;
  body.threshold = { ...(body.threshold || {}), strategy: $("teach-strategy").value,
    k: parseFloat($("teach-k").value || "8") };
  if (body.threshold.strategy === "sigma") body.threshold.per_pixel = $("teach-perpixel").checked;
  const saved = await saveRecipe(r.id, body);
  $("teach-save-msg").textContent = saved ? `Saved as v${saved.version}` : $("recipe-msg").textContent;
  $("teach-save-msg").className = "msg small " + (saved ? "ok" : "err");
}

/** The first step, in the verdict banner while the selected recipe is not prepared:
    what to do next and a one-click Teach & prepare. */
function renderNextStep() {
  const sum = store.currentRecipe(), sys = store.get("system");
  const box = $("next-step");
  const st = sum && (sum.prepare || {}).state;
  box.hidden = !sum || !sys || sum.is_prepared || st === "preparing";
  if (box.hidden) return;
  const part = sys.simulator && sys.simulator.name;
  const fits = part && forBench(store.get("recipes")).some((r) => r.id === sum.id);
  const how = sum.needs_teach ? "teach it on good parts and prepare it" : "prepare it";
  $("next-text").textContent = (st === "failed" ? `Preparing ${sum.id} failed — try again: ` : "Next: ") +
    (fits ? `recipe ${sum.id} fits the part on the bench (${part}); ${how}, then inspect.`
      : `recipe ${sum.id} is not prepared; ${how}, then inspect.`);
  const allowed = new Set(sys.allowed_actions || []).has("prepare");
  $("next-go").disabled = !allowed;
  if (!$("next-go").classList.contains("locked")) {
    $("next-go").title = allowed ? `Prepare ${sum.id} (Teach tab, step 3)` : `Disabled: not while the station is ${sys.state}`;
  }
}

async function prepareSelected() {
  const recipe = store.get("recipe");
  if (!recipe) return;
  const r = await post(`/api/v1/recipes/${encodeURIComponent(recipe)}/prepare`, undefined, "prepare");
  if (r) await refreshRecipes();
}

export function init() {
  store.subscribe(["recipes", "recipe", "system"], renderNextStep);
  $("next-go").addEventListener("click", prepareSelected);
  store.subscribe("recipeDoc", fillForm);
  onCurrentRecipe(renderProgress);
  store.subscribe("system", ({ system }) => {
    $("teach-go").disabled = !new Set(system.allowed_actions || []).has("prepare");
  });
  $("teach-save").addEventListener("click", saveSettings);
  $("teach-go").addEventListener("click", prepareSelected);
  $("teach-continue").addEventListener("click", async () => {
    $("teach-ask").hidden = true;
    await post(`/api/v1/recipes/${encodeURIComponent(store.get("recipe"))}/prepare/continue`, undefined, "continue teaching");
  });
  $("teach-verify").addEventListener("click", inspectOne);
}
