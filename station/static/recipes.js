/* Recipes: the picker in the top bar with its prepared/not-prepared chip, the recipe
   filter of the filmstrip, and the Recipe tab's JSON editor (saving makes a new version;
   the server refuses roles below admin and the page shows its answer).

   Writes `recipes`, `recipe` and `recipeDoc` to the store; the teach wizard follows them. */
import { api } from "./api.js";
import * as store from "./state.js";
import { $, esc, failed } from "./ui.js";

const RECIPE_KEY = "station.recipe";
let seq = 0;
let wanted = null;     // the recipe just saved: selected by the next refresh

export async function refreshRecipes() {
  // Answers can overtake each other; only the newest request may write.
  const mine = ++seq;
  let data;
  try { data = await api("GET", "/api/v1/recipes"); } catch (_) { return; }
  if (mine !== seq) return;
  const recipes = data.items;
  let recipe = wanted || store.get("recipe");
  wanted = null;
  if (!recipe || !recipes.some((r) => r.id === recipe)) {
    const stored = sessionStorage.getItem(RECIPE_KEY);
    const fits = forBench(recipes);
    const pick = recipes.find((r) => r.id === stored) || fits.find((r) => r.is_prepared) ||
      fits[0] || recipes.find((r) => r.is_prepared) || recipes[0];
    recipe = pick ? pick.id : null;
  }
  store.set({ recipes, recipe });
  await loadRecipe();
}

/** The recipes made for the part on the simulator's bench (their teach step uses its
    scene) that this station's devices can run; [] on a line (no bench). */
export function forBench(recipes) {
  const sys = store.get("system");
  const part = sys && sys.simulator && sys.simulator.name;
  if (!part) return [];
  const scene = String(part).split("#")[0], have = new Set(sys.devices || []);
  return recipes.filter((r) => (r.parts || []).includes(scene) &&
    (r.devices || []).every((d) => have.has(d)));
}

/** Fetch the selected recipe in full (store `recipeDoc`; null when none is selected). */
export async function loadRecipe() {
  const id = store.get("recipe");
  if (!id) { store.set({ recipeDoc: null }); return; }
  try {
    store.set({ recipeDoc: await api("GET", `/api/v1/recipes/${encodeURIComponent(id)}`) });
  } catch (err) { failed(err, "load recipe"); }
}

/** A prepare-progress event: the recipe's summary shows it (the chip, the wizard). */
export function prepareProgress(d) {
  const recipes = store.get("recipes");
  if (!recipes.some((r) => r.id === d.recipe_id)) return;
  store.set({ recipes: recipes.map((r) => r.id !== d.recipe_id ? r :
    { ...r, prepare: { state: "preparing", done: d.done, total: d.total, text: d.text } }) });
}

/** fn(summary) whenever the selected recipe's summary is another (selection or update). */
export function onCurrentRecipe(fn) {
  let last = fn;   // (a value no summary is: the first notification always calls fn)
  store.subscribe(["recipes", "recipe"], () => {
    const sum = store.currentRecipe();
    if (sum !== last) { last = sum; fn(sum); }
  });
}

let optionsHtml = null, filterHtml = null;
function renderPicker({ recipes, recipe }) {
  // Rebuilt only when the options change (a progress event must not close an open list).
  const html = recipes.map((r) =>
    `<option value="${esc(r.id)}">${esc(r.id)} · ${esc(r.method)} v${r.version}${r.is_prepared ? "" : " (not prepared)"}</option>`).join("");
  const sel = $("recipe");
  if (html !== optionsHtml) { sel.innerHTML = html; optionsHtml = html; }
  if (recipe) sel.value = recipe;
  const fhtml = `<option value="">All recipes</option>` +
    recipes.map((r) => `<option value="${esc(r.id)}">${esc(r.id)}</option>`).join("");
  if (fhtml !== filterHtml) {
    const fr = $("f-recipe"), keep = fr.value;
    fr.innerHTML = fhtml; filterHtml = fhtml;
    fr.value = keep;
  }
}

function renderChip(r) {
  const c = $("recipe-prep");
  if (!r) { c.textContent = "no recipes"; c.className = "chip chip-warn"; return; }
  const p = r.prepare || {};
  if (p.state === "preparing") { c.textContent = `teaching ${p.done || 0}/${p.total || "?"}`; c.className = "chip chip-warn"; }
  else if (r.is_prepared) { c.textContent = "prepared"; c.className = "chip chip-ok"; }
  else if (p.state === "failed") { c.textContent = "prepare failed"; c.className = "chip chip-nok"; }
  else { c.textContent = "not prepared"; c.className = "chip chip-warn"; }
}

// ------------------------------------------------------------------ the JSON editor
function renderEditor({ recipeDoc: r }) {
  if (!r) { $("recipe-json").value = ""; return; }
  const body = {};
  for (const [k, v] of Object.entries(r)) {
    if (!["version", "is_prepared", "prepare", "needs_teach", "parts", "devices",
      "expected_false_reject_rate", "min_teach_parts", "false_reject"].includes(k)) body[k] = v;
  }
  $("recipe-json").value = JSON.stringify(body, null, 2);
}

function recipeMsg(text, kind) {
  $("recipe-msg").textContent = text;
  $("recipe-msg").className = "msg " + (kind || "");
}

/** PUT a recipe (a new version); selects it. The saved summary, or undefined if refused. */
export async function saveRecipe(id, body) {
  try {
    const r = await api("PUT", `/api/v1/recipes/${encodeURIComponent(id)}`, body);
    recipeMsg(`Saved ${r.id} as version ${r.version} — prepare it before running parts.`, "ok");
    wanted = r.id;
    await refreshRecipes();
    return r;
  } catch (err) {
    recipeMsg(`Refused (${err.status}): ${err.message}` + (err.hint ? ` — ${err.hint}` : ""), "err");
    return undefined;
  }
}

export function init() {
  store.subscribe(["recipes", "recipe"], renderPicker);
  onCurrentRecipe(renderChip);
  store.subscribe("recipeDoc", renderEditor);
  $("recipe").addEventListener("change", async (e) => {
    store.set({ recipe: e.target.value });
    sessionStorage.setItem(RECIPE_KEY, e.target.value);
    await loadRecipe();
  });
  $("recipe-save").addEventListener("click", () => {
    let body;
    try { body = JSON.parse($("recipe-json").value); } catch (err) { recipeMsg("Not valid JSON: " + err.message, "err"); return; }
    saveRecipe(store.get("recipe"), body);
  });
  $("recipe-new").addEventListener("click", () => {
    const id = $("recipe-new-id").value.trim();
    if (!id) { recipeMsg("Give the new recipe an id", "err"); return; }
    let body;
    try { body = JSON.parse($("recipe-json").value); } catch (err) { recipeMsg("Not valid JSON: " + err.message, "err"); return; }
    body.id = id;
    saveRecipe(id, body);
  });
  $("recipe-reload").addEventListener("click", loadRecipe);
}
