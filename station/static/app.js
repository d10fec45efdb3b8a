/* Operator dashboard of the inspection station — the entry module.

   Plain JS as native ES modules: no build, no library, nothing fetched from outside the
   station. Every data call carries the bearer token kept in sessionStorage; the server
   decides what a role may do, the page only labels it (🔒) and shows the answer.

   The modules, each with one job (all in station/static/, imported relatively):
     state.js      the shared state: one small store with subscribe/notify
     api.js        REST calls with the token, ApiError, authenticated images
     ui.js         DOM and formatting helpers, toasts
     stream.js     the live event stream (server-sent events over fetch)
     events.js     the Events tab's log
     system.js     system state, conditions and the run controls
     verdict.js    the verdict banner; putting a result on screen
     viewer.js     the score image, outlines, defect table, zoom and pan
     optics.js     defect classes (colour, icon, legend) and the lens panel, power map
     filmstrip.js  recent results, filters, browsing, back to live
     stats.js      counters and the cycle-time trend (drawn by chart.js)
     recipes.js    recipe picker and the JSON editor
     teach.js      the teach wizard; calibration.js the LFG calibration card
     devices.js    devices and the webhook outbox
     sim.js        the simulator panel
     bench.js      the Charts tab (the evaluation's PNG charts)
     replays.js    recent replays (admin)
     tokens.js     the Tokens tab: issue, list and revoke access tokens (admin)
   This module wires them: the login, the start-up order, what each event of the stream
   does, the tabs and the fallback polls.

   For automation the page sets <body data-ready> once it is wired up after a login; it
   defines no globals (debug in the console with the devtools' module scope, or
   `(await import("/static/state.js")).snapshot()`). */
import { onUnauthorized, api } from "./api.js";
import * as bench from "./bench.js";
import * as calibration from "./calibration.js";
import { refreshDevices } from "./devices.js";
import { loadHistory, logEvent } from "./events.js";
import * as filmstrip from "./filmstrip.js";
import * as optics from "./optics.js";
import * as recipes from "./recipes.js";
import * as replays from "./replays.js";
import * as sim from "./sim.js";
import * as store from "./state.js";
import { refreshStats } from "./stats.js";
import * as stream from "./stream.js";
import * as system from "./system.js";
import * as teach from "./teach.js";
import * as tokens from "./tokens.js";
import { $, failed, toast } from "./ui.js";
import * as verdict from "./verdict.js";
import * as viewer from "./viewer.js";

const TOKEN_KEY = "station.token";
const ROLES = ["operator", "line", "admin"];

// ------------------------------------------------------------------ login
function showLogin(msg) {
  stream.stop();
  delete document.body.dataset.ready;
  $("login").hidden = false;
  $("login-msg").textContent = msg || "";
  $("login-msg").className = "msg" + (msg ? " err" : "");
  $("login-token").focus();
}

async function login(token) {
  store.set({ token });
  try {
    const me = await api("GET", "/api/v1/dashboard/whoami");
    sessionStorage.setItem(TOKEN_KEY, token);
    store.set({ signedIn: true, role: me.role, mode: me.mode, stopRole: me.stop_role || "line" });
    $("login").hidden = true;
    await start();
  } catch (err) {
    sessionStorage.removeItem(TOKEN_KEY);
    store.set({ signedIn: false });
    showLogin(err.status === 401 ? "Token not accepted: " + err.message : failed(err, "login"));
  }
}

function applyRole({ role, mode, stopRole }) {
  $("role").textContent = role ? role.toUpperCase() : "";
  $("role").className = "chip " + (role === "admin" ? "chip-warn" : role === "line" ? "chip-ok" : "");
  // Stop and Halt: an operator may use them where the station's setting allows it.
  ["btn-stop", "btn-halt"].forEach((id) => { $(id).dataset.needs = stopRole || "line"; });
  const have = ROLES.indexOf(role);
  document.querySelectorAll("[data-needs]").forEach((b) => {
    const need = b.dataset.needs;
    const locked = have < ROLES.indexOf(need);
    b.classList.toggle("locked", locked);
    b.title = locked ? `needs the ${need} role (you are ${role}); the station will refuse` : "";
  });
  $("mode-badge").hidden = mode !== "simulator";
  document.querySelectorAll(".sim-only").forEach((e) => { e.hidden = mode !== "simulator"; });
  $("tab-sim").hidden = mode !== "simulator";
  $("tab-tokens").hidden = role !== "admin";
  if (store.get("system")) system.renderButtons();   // a disabled button's tooltip says why
}

// ------------------------------------------------------------------ start-up
let timers = [];
async function start() {
  store.set({ shown: null });
  // The history first, then the stream from its last id, then everything else: an event
  // that happens while the page loads is replayed by the stream, never lost in between.
  const [, , newest] = await Promise.all([system.refreshSystem(), sim.loadScenes(), loadHistory()]);
  if (newest !== null) stream.seenUpTo(newest);
  stream.start({ onEvent: handle, onReconnect: repair, onUnauthorized: showLogin });
  await Promise.all([recipes.refreshRecipes(), refreshStats(), refreshDevices(), filmstrip.refreshFilm(),
    bench.loadCharts(), calibration.refreshCalibration()]);
  if (store.get("live") && !store.get("shown") && filmstrip.newest()) verdict.showResult(filmstrip.newest());
  document.body.dataset.ready = "1";   // for automation: the page is wired up
  timers.forEach(clearInterval);
  // Fallback polls: the event stream carries everything, these only repair a missed beat.
  timers = [setInterval(system.refreshSystem, 5000), setInterval(refreshDevices, 10000)];
}

/** After the stream dropped and came back: what it may have missed. */
function repair() {
  system.refreshSystem(); refreshStats(); filmstrip.refreshFilm();
}

// ------------------------------------------------------------------ what an event does
let statsTimer = null;
// Throttle, not debounce: in continuous mode results never pause long enough for a
// debounce to fire, and the counters must still move.
function soon(fn, ms) {
  if (statsTimer) return;
  statsTimer = setTimeout(() => { statsTimer = null; fn(); }, ms || 250);
}

async function handle(e) {
  logEvent(e);
  const d = e.data;
  switch (e.type) {
    case "StateChanged":
      system.refreshSystem();
      if (d.new === "Error" || d.old === "Error") refreshDevices();
      break;
    case "AcquisitionDone":
      // The banner keeps the last verdict until the next one: the top bar shows the part
      // in the machine (in continuous mode the banner would otherwise never show a verdict).
      $("cur-part").textContent = d.part_id;
      break;
    case "ResultReady":
      soon(async () => { await refreshStats(); await filmstrip.refreshFilm(); filmstrip.markFilm(); });
      if (store.get("live")) verdict.showLatest(d.job_id);
      break;
    case "RecipePrepareProgress":
      recipes.prepareProgress(d);
      break;
    case "RecipePrepared":
      toast(`Recipe ${d.recipe_id} prepared`, "info");
      await recipes.refreshRecipes(); system.refreshSystem();
      break;
    case "RecipePrepareFailed":
      toast(`Preparing ${d.recipe_id} failed`, "", d.error);
      await recipes.refreshRecipes();
      break;
    case "TeachPartRequested":
      teach.askForPart(d.what);
      break;
    case "ConditionRaised":
      system.refreshSystem(); refreshDevices();
      break;
    case "PartPlaced":
      system.refreshSystem();
      break;
    case "LfgCalibrationProgress":
      calibration.calibrationProgress({ state: "running", ...d });
      break;
    case "LfgCalibrated":
      toast("LFG calibrated", "info");
      calibration.refreshCalibration();
      break;
    case "LfgCalibrationFailed":
      calibration.calibrationProgress({ state: "failed", error: d.error });
      toast("LFG calibration failed", "", d.error);
      break;
    default:
  }
}

// ------------------------------------------------------------------ wiring
store.subscribe(["role", "mode", "stopRole"], applyRole);
[system, verdict, viewer, optics, filmstrip, recipes, teach, calibration, sim, bench, replays,
  tokens]
  .forEach((m) => m.init());
onUnauthorized(showLogin);

$("login-form").addEventListener("submit", (e) => {
  e.preventDefault();
  login($("login-token").value.trim());
});
$("logout").addEventListener("click", () => {
  sessionStorage.removeItem(TOKEN_KEY);
  store.set({ token: "", signedIn: false });
  $("login-token").value = "";
  showLogin("Logged out");
});

document.querySelectorAll(".tab").forEach((t) => t.addEventListener("click", () => {
  document.querySelectorAll(".tab").forEach((x) => x.classList.toggle("active", x === t));
  document.querySelectorAll(".tab-body").forEach((b) => b.classList.toggle("active", b.dataset.body === t.dataset.tab));
}));

// The side panel's tabs opened wide over the page (below the top bar), and back.
$("tabs-expand").addEventListener("click", () => {
  const panel = document.querySelector(".tabs-panel");
  const wide = !panel.classList.contains("expanded");
  const bar = document.querySelector(".topbar").getBoundingClientRect();
  document.documentElement.style.setProperty("--top", Math.ceil(bar.bottom + 10) + "px");
  panel.classList.toggle("expanded", wide);
  $("tabs-expand").setAttribute("aria-pressed", String(wide));
  $("tabs-expand").textContent = wide ? "⤡ Narrow" : "⤢ Wide";
});

window.addEventListener("beforeunload", stream.stop);
const saved = sessionStorage.getItem(TOKEN_KEY) || "";
if (saved) login(saved); else showLogin("");
