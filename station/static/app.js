/* Operator dashboard of the inspection station.

   Plain JS, no build, no library, nothing fetched from outside the station.
   Every data call carries the bearer token kept in sessionStorage; the server
   decides what a role may do, the page only labels it (🔒) and shows the answer.

   Live updates come from the server-sent events at /api/v1/events. EventSource
   cannot send an Authorization header, so the stream is read with fetch() and
   parsed here (same wire format, reconnecting with Last-Event-ID). */
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const TOKEN_KEY = "station.token";
  const ROLES = ["operator", "line", "admin"];

  const S = {
    token: sessionStorage.getItem(TOKEN_KEY) || "",
    role: null, mode: null, system: null,
    recipes: [], recipe: null,          // summaries; selected id
    shown: null,                        // result on screen
    live: true,                         // follow new results
    film: [], filmNext: null,
    selected: -1,                       // defect index
    lastEventId: 0, stream: null,
    scenes: [], teachRecipe: null,
    blobs: new Map(),
  };

  // ------------------------------------------------------------------ API
  class ApiError extends Error {
    constructor(status, body) {
      const e = (body && body.error) || {};
      super(e.message || (body && body.detail) || `HTTP ${status}`);
      this.status = status; this.hint = e.hint || null; this.code = e.code || null;
    }
  }

  async function api(method, path, body) {
    const init = { method, headers: { Authorization: "Bearer " + S.token } };
    if (body !== undefined) {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    const res = await fetch(path, init);
    let data = null;
    const text = await res.text();
    try { data = text ? JSON.parse(text) : null; } catch (_) { data = { detail: text }; }
    if (res.status === 401) { showLogin((data && data.error && data.error.message) || "Please log in"); }
    if (!res.ok) throw new ApiError(res.status, data);
    return data;
  }

  /** An authenticated image as an object URL (cached; <img src> cannot send the token). */
  function blobUrl(path) {
    // The promise is cached, so the filmstrip and the viewer share one download.
    if (S.blobs.has(path)) return S.blobs.get(path);
    const p = (async () => {
      const res = await fetch(path, { headers: { Authorization: "Bearer " + S.token } });
      if (!res.ok) throw new ApiError(res.status, null);
      return URL.createObjectURL(await res.blob());
    })();
    S.blobs.set(path, p);
    p.catch(() => S.blobs.delete(path));
    if (S.blobs.size > 120) {           // keep memory bounded on a shift-long session
      const [old, u] = S.blobs.entries().next().value;
      S.blobs.delete(old);
      u.then((url) => URL.revokeObjectURL(url), () => {});
    }
    return p;
  }

  function toast(msg, kind, hint) {
    const t = document.createElement("div");
    t.className = "toast " + (kind || "");
    t.innerHTML = "<b></b><span></span>";
    t.firstChild.textContent = msg;
    t.lastChild.textContent = hint || "";
    $("toasts").appendChild(t);
    setTimeout(() => t.remove(), kind === "info" ? 3500 : 8000);
  }

  function failed(err, what) {
    const msg = (what ? what + ": " : "") + (err.status ? `${err.status} — ` : "") + err.message;
    toast(msg, "", err.hint);
    return msg;
  }

  async function act(what, fn) {
    try { return await fn(); } catch (err) { failed(err, what); return undefined; }
  }

  const fmtTime = (t) => t ? new Date(t * 1000).toLocaleTimeString([], { hour12: false }) : "—";
  const num = (v, d) => (v === null || v === undefined || !isFinite(v)) ? "—" : Number(v).toFixed(d);
  const esc = (s) => String(s == null ? "" : s).replace(/[&<>"']/g, (c) =>
    ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));

  // ------------------------------------------------------------------ login
  function showLogin(msg) {
    stopStream();
    delete document.body.dataset.ready;
    $("login").hidden = false;
    $("login-msg").textContent = msg || "";
    $("login-msg").className = "msg" + (msg ? " err" : "");
    $("login-token").focus();
  }

  async function login(token) {
    S.token = token;
    try {
      const me = await api("GET", "/api/v1/dashboard/whoami");
      sessionStorage.setItem(TOKEN_KEY, token);
      S.role = me.role; S.mode = me.mode;
      $("login").hidden = true;
      await start();
    } catch (err) {
      sessionStorage.removeItem(TOKEN_KEY);
      showLogin(err.status === 401 ? "Token not accepted: " + err.message : failed(err, "login"));
    }
  }

  $("login-form").addEventListener("submit", (e) => {
    e.preventDefault();
    login($("login-token").value.trim());
  });
  $("logout").addEventListener("click", () => {
    sessionStorage.removeItem(TOKEN_KEY);
    S.token = ""; $("login-token").value = "";
    showLogin("Logged out");
  });

  function applyRole() {
    $("role").textContent = S.role ? S.role.toUpperCase() : "";
    $("role").className = "chip " + (S.role === "admin" ? "chip-warn" : S.role === "line" ? "chip-ok" : "");
    const have = ROLES.indexOf(S.role);
    document.querySelectorAll("[data-needs]").forEach((b) => {
      const need = b.dataset.needs;
      const locked = have < ROLES.indexOf(need);
      b.classList.toggle("locked", locked);
      b.title = locked ? `needs the ${need} role (you are ${S.role}); the station will refuse` : "";
    });
    $("mode-badge").hidden = S.mode !== "simulator";
    document.querySelectorAll(".sim-only").forEach((e) => { e.hidden = S.mode !== "simulator"; });
    $("tab-sim").hidden = S.mode !== "simulator";
  }

  // ------------------------------------------------------------------ start-up
  let timers = [];
  async function start() {
    applyRole();
    S.shown = null;
    // The history first, then the stream from its last id, then everything else: an event
    // that happens while the page loads is replayed by the stream, never lost in between.
    await Promise.all([refreshSystem(), loadScenes(), loadHistory()]);
    startStream();
    await Promise.all([refreshRecipes(), refreshStats(), refreshDevices(), refreshFilm(),
      loadCharts(), refreshCalibration()]);
    if (S.live && !S.shown && S.film.length) showResult(S.film[0]);
    document.body.dataset.ready = "1";   // for automation: the page is wired up
    timers.forEach(clearInterval);
    // Fallback polls: the event stream carries everything, these only repair a missed beat.
    timers = [setInterval(refreshSystem, 5000), setInterval(refreshDevices, 10000)];
  }

  // ------------------------------------------------------------------ system state
  async function refreshSystem() {
    if (!S.token) return;
    let sys;
    try { sys = await api("GET", "/api/v1/system"); } catch (_) { return; }
    S.system = sys;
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
    $("teach-go").disabled = !allowed.has("prepare");
    const stages = {};
    Object.values(sys.in_flight || {}).forEach((st) => { stages[st] = (stages[st] || 0) + 1; });
    $("cur-stage").textContent = busy ? Object.entries(stages).map(([st, n]) => `${n} ${st}`).join(" · ") : "";
    const conds = sys.conditions || [];
    $("conditions").hidden = conds.length === 0 && sys.state !== "Halted";
    $("cond-list").innerHTML = conds.length ? conds.map((c) =>
      `<li><b>${esc(c.device || "station")}</b> · ${esc(c.text)} <span class="small">(${esc(c.code)}, since ${fmtTime(c.since)})</span></li>`).join("")
      : `<li>Station halted — reset to resume</li>`;
    if (sys.simulator) {
      $("sim-current").textContent = sys.simulator.name || "—";
      $("sim-truth").innerHTML = (sys.simulator.defects || []).map((d) =>
        `<li>${esc(d.name)} (${esc(d.kind)})${d.center_mm ? " at " + d.center_mm.map((v) => num(v, 2)).join(", ") + " mm" : ""}</li>`).join("");
    }
  }

  async function post(path, body, what) {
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

  async function inspectOne() {
    if (!S.recipe) { toast("Select a recipe first"); return; }
    const pid = partId();
    const before = S.shown;
    // Busy first: the result can arrive (over the stream) before the POST has answered.
    S.live = true; $("live").hidden = true;
    $("cur-part").textContent = pid;
    setBusy(pid, "queued");
    const r = await post("/api/v1/jobs", { part_id: pid, recipe_id: S.recipe }, "start inspection");
    if (!r && before && S.shown === before) showResult(before);
  }
  $("btn-single").addEventListener("click", inspectOne);
  // A barcode scanner types the part id and Enter: inspect it.
  $("part-id").addEventListener("keydown", (e) => {
    if (e.key === "Enter" && !$("btn-single").disabled) { e.preventDefault(); inspectOne(); }
  });
  $("btn-cont").addEventListener("click", () => {
    if (!S.recipe) { toast("Select a recipe first"); return; }
    S.live = true;
    post("/api/v1/system/continuous", { recipe_id: S.recipe, part_prefix: $("part-id").value.trim() || "cont" },
      "start continuous");
  });
  $("btn-stop").addEventListener("click", () => act("stop", async () => {
    await api("DELETE", "/api/v1/system/continuous"); await refreshSystem();
  }));
  $("btn-halt").addEventListener("click", () => post("/api/v1/system/halt", undefined, "halt"));
  $("btn-reset").addEventListener("click", () => post("/api/v1/system/reset", undefined, "reset"));
  $("cond-reset").addEventListener("click", () => post("/api/v1/system/reset", undefined, "reset"));

  // ------------------------------------------------------------------ recipes
  let recipeSeq = 0;
  async function refreshRecipes() {
    // Answers can overtake each other; only the newest request may write.
    const mine = ++recipeSeq;
    let data;
    try { data = await api("GET", "/api/v1/recipes"); } catch (_) { return; }
    if (mine !== recipeSeq) return;
    S.recipes = data.items;
    const stored = sessionStorage.getItem("station.recipe");
    if (!S.recipe || !S.recipes.some((r) => r.id === S.recipe)) {
      const pick = S.recipes.find((r) => r.id === stored) || S.recipes.find((r) => r.is_prepared) || S.recipes[0];
      S.recipe = pick ? pick.id : null;
    }
    const sel = $("recipe");
    sel.innerHTML = S.recipes.map((r) =>
      `<option value="${esc(r.id)}">${esc(r.id)} · ${esc(r.method)} v${r.version}${r.is_prepared ? "" : " (not prepared)"}</option>`).join("");
    if (S.recipe) sel.value = S.recipe;
    renderTeach();
    const fr = $("f-recipe"), keep = fr.value;
    fr.innerHTML = `<option value="">All recipes</option>` +
      S.recipes.map((r) => `<option value="${esc(r.id)}">${esc(r.id)}</option>`).join("");
    fr.value = keep;
    renderRecipeChip();
    await loadTeach();
  }

  function current() { return S.recipes.find((r) => r.id === S.recipe); }

  function renderRecipeChip() {
    const r = current(), c = $("recipe-prep");
    if (!r) { c.textContent = "no recipes"; c.className = "chip chip-warn"; return; }
    const p = r.prepare || {};
    if (p.state === "preparing") { c.textContent = `teaching ${p.done || 0}/${p.total || "?"}`; c.className = "chip chip-warn"; }
    else if (r.is_prepared) { c.textContent = "prepared"; c.className = "chip chip-ok"; }
    else if (p.state === "failed") { c.textContent = "prepare failed"; c.className = "chip chip-nok"; }
    else { c.textContent = "not prepared"; c.className = "chip chip-warn"; }
  }

  $("recipe").addEventListener("change", async (e) => {
    S.recipe = e.target.value;
    sessionStorage.setItem("station.recipe", S.recipe);
    renderRecipeChip();
    await loadTeach();
  });

  // Recipe editor (JSON) — the server refuses roles below admin and the page shows why.
  async function loadRecipeJson() {
    if (!S.recipe) { $("recipe-json").value = ""; S.teachRecipe = null; return; }
    try {
      const r = await api("GET", `/api/v1/recipes/${encodeURIComponent(S.recipe)}`);
      S.teachRecipe = r;
      const body = {};
      for (const [k, v] of Object.entries(r)) {
        if (!["version", "is_prepared", "prepare", "needs_teach"].includes(k)) body[k] = v;
      }
      $("recipe-json").value = JSON.stringify(body, null, 2);
    } catch (err) { failed(err, "load recipe"); }
  }

  function recipeMsg(text, kind) {
    $("recipe-msg").textContent = text;
    $("recipe-msg").className = "msg " + (kind || "");
  }

  async function saveRecipe(id, body) {
    try {
      const r = await api("PUT", `/api/v1/recipes/${encodeURIComponent(id)}`, body);
      recipeMsg(`Saved ${r.id} as version ${r.version} — prepare it before running parts.`, "ok");
      S.recipe = r.id;
      await refreshRecipes();
      return r;
    } catch (err) {
      recipeMsg(`Refused (${err.status}): ${err.message}` + (err.hint ? ` — ${err.hint}` : ""), "err");
      return undefined;
    }
  }

  $("recipe-save").addEventListener("click", () => {
    let body;
    try { body = JSON.parse($("recipe-json").value); } catch (err) { recipeMsg("Not valid JSON: " + err.message, "err"); return; }
    saveRecipe(S.recipe, body);
  });
  $("recipe-new").addEventListener("click", () => {
    const id = $("recipe-new-id").value.trim();
    if (!id) { recipeMsg("Give the new recipe an id", "err"); return; }
    let body;
    try { body = JSON.parse($("recipe-json").value); } catch (err) { recipeMsg("Not valid JSON: " + err.message, "err"); return; }
    body.id = id;
    saveRecipe(id, body);
  });
  $("recipe-reload").addEventListener("click", loadRecipeJson);

  // ------------------------------------------------------------------ teach wizard
  async function loadTeach() {
    await loadRecipeJson();
    const r = S.teachRecipe, sum = current();
    if (!r || !sum) { $("teach-recipe").textContent = "No recipe selected"; return; }
    $("teach-recipe").innerHTML =
      `<b>${esc(r.id)}</b> v${r.version} · method <b>${esc(r.method)}</b><br>` +
      `${esc(r.description || "")}<br>` +
      (sum.needs_teach ? "This recipe needs teaching before parts are judged." : "This method needs no reference; preparing records the set-up.");
    const refSel = $("teach-ref");
    const names = S.scenes.map((s) => s.name);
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
    renderTeach();
  }

  function renderTeach() {
    const sum = current();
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
      $("teach-text").textContent = "Prepared" + (p.prepared_at ? " at " + fmtTime(p.prepared_at) : "");
    } else {
      steps[2].classList.add("active");
      bar.style.width = "0";
      $("teach-text").textContent = "Not prepared yet";
    }
    $("teach-done").textContent = sum.is_prepared ? "Ready to inspect. " : "Prepare first. ";
    $("teach-verify").disabled = !sum.is_prepared;
    if (st !== "preparing") $("teach-ask").hidden = true;
  }

  $("teach-save").addEventListener("click", async () => {
    const r = S.teachRecipe;
    if (!r) return;
    const body = JSON.parse($("recipe-json").value || "{}");
    const ref = $("teach-ref").value || null;
    const n = parseInt($("teach-n").value || "0", 10);
    // In simulation, statistics from N different parts of the lot (not N scans of one part).
    const lot = S.mode === "simulator" && $("teach-lot").checked && ref && n > 0;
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
  });
  $("teach-go").addEventListener("click", async () => {
    if (!S.recipe) return;
    const r = await post(`/api/v1/recipes/${encodeURIComponent(S.recipe)}/prepare`, undefined, "prepare");
    if (r) await refreshRecipes();
  });
  $("teach-continue").addEventListener("click", async () => {
    $("teach-ask").hidden = true;
    await post(`/api/v1/recipes/${encodeURIComponent(S.recipe)}/prepare/continue`, undefined, "continue teaching");
  });
  $("teach-verify").addEventListener("click", inspectOne);

  // ------------------------------------------------------------------ LFG calibration
  function hasLfg() {
    const devs = (S.system && S.system.devices) || [];
    return devs.includes("lfg") && devs.includes("camera");
  }

  async function refreshCalibration() {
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
    calProgress(p);
  }

  function calProgress(p) {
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

  $("lfg-cal-go").addEventListener("click", async () => {
    const r = await act("LFG calibration", () => api("POST", "/api/v1/calibration/lfg"));
    if (r) calProgress(r.progress || {});
  });

  // ------------------------------------------------------------------ verdict + image
  function setBusy(pid, stage) {
    if (!S.live) return;
    const v = $("verdict");
    v.className = "verdict v-busy";
    $("verdict-word").textContent = "…";
    $("verdict-reason").textContent = `Inspecting ${pid}`;
    $("verdict-pose").textContent = "";
    $("verdict-meta").textContent = stage || "";
    $("ack").hidden = true; $("ack-info").textContent = "";
  }

  async function showResult(r) {
    S.shown = r;
    S.selected = -1;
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
      (total !== null ? ` · cycle ${LfChart.fmt(total)}` : "") + ` · job ${r.job_id.slice(0, 8)}`;
    // The part's placement relative to the taught reference (registered recipes).
    const pose = c.pose;
    $("verdict-pose").textContent = pose && pose.shift_mm ?
      `pose: shift (${num(pose.shift_mm[0], 2)}, ${num(pose.shift_mm[1], 2)}) mm · rotation ${num(pose.rotation_deg, 1)}°` : "";
    if ($("cur-part").textContent === "—") $("cur-part").textContent = r.part_id;
    $("ack").hidden = !(verdict === "NOK" || r.result_state === "Failed") || !!r.acknowledged_at;
    $("ack-info").textContent = r.acknowledged_at ? `acknowledged ${fmtTime(r.acknowledged_at)} by ${r.acknowledged_by}` : "";
    renderDefects(c);
    markFilm();
    await showImage(r);
  }

  async function showImage(r) {
    const c = r.content || {};
    const img = $("img");
    const has = c.artifacts && c.artifacts["score.png"];
    $("img-empty").hidden = !!has;
    img.hidden = !has;
    $("overlay").innerHTML = "";
    if (!has) { $("img-caption").textContent = ""; return; }
    let url;
    try { url = await blobUrl(`/api/v1/results/${r.job_id}/artifacts/score.png`); }
    catch (err) { $("img-empty").hidden = false; $("img-empty").textContent = "Image expired"; img.hidden = true; return; }
    if (S.shown !== r) return;            // a newer result arrived meanwhile
    if (img.src !== url || !img.complete) {
      // Setting the same src again fires no load event: only wait for a real load, bounded.
      await new Promise((ok) => {
        const t = setTimeout(ok, 5000);
        img.onload = img.onerror = () => { clearTimeout(t); ok(); };
        img.src = url;
      });
    }
    if (S.shown !== r) return;
    const [h, w] = c.image_shape || [img.naturalHeight, img.naturalWidth];
    $("img-caption").textContent = `${w} × ${h} px · ${(r.content.recipe || {}).method || ""} score`;
    drawOverlay(c, w, h);
    fit();
  }

  function drawOverlay(c, w, h) {
    const svg = $("overlay");
    svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
    const img = $("img");
    svg.style.width = img.naturalWidth + "px"; svg.style.height = img.naturalHeight + "px";
    svg.innerHTML = (c.defects || []).map((d, i) => {
      const [t, l, b, r] = d.bbox_px || [0, 0, 0, 0];
      const pad = 0.6;
      return `<rect class="d" data-i="${i}" x="${l - pad}" y="${t - pad}" width="${r - l + 2 * pad}" height="${b - t + 2 * pad}" rx="0.6"/>` +
        `<text data-i="${i}" x="${r + pad + 0.3}" y="${t - pad}" dominant-baseline="hanging">${i}</text>`;
    }).join("");
    labelSize();
    svg.querySelectorAll("rect.d").forEach((el) => {
      el.addEventListener("mouseenter", () => highlight(+el.dataset.i, false));
      el.addEventListener("mouseleave", () => highlight(S.selected, false));
      el.addEventListener("click", (e) => { e.stopPropagation(); select(+el.dataset.i, false); });
    });
  }

  function renderDefects(c) {
    const defects = c.defects || [];
    const failing = new Set();
    // A tolerance code that failed names the defects it counted: mark their grades.
    (c.tolerance || []).forEach((t) => { if (t.ok === false) (t.defects || []).forEach((i) => failing.add(i)); });
    $("defect-count").textContent = defects.length;
    $("defect-count").className = "chip " + (defects.length ? "chip-nok" : "chip-ok");
    $("defect-empty").hidden = defects.length > 0;
    const tb = $("defect-table").querySelector("tbody");
    tb.innerHTML = defects.map((d, i) => {
      const [x, y] = d.center_mm || [null, null];
      return `<tr data-i="${i}"><td>${i}</td><td>${num(x, 2)}</td><td>${num(y, 2)}</td>` +
        `<td>${num(d.area_mm2, 3)}</td><td class="${failing.has(i) ? "fail" : ""}">${num(d.grade_mm, 3)}</td>` +
        `<td>${num(d.score, 3)}</td><td>${num(d.score_ratio, 1)}</td></tr>`;
    }).join("");
    tb.querySelectorAll("tr").forEach((tr) => {
      tr.addEventListener("mouseenter", () => highlight(+tr.dataset.i, false));
      tr.addEventListener("mouseleave", () => highlight(S.selected, false));
      tr.addEventListener("click", () => select(+tr.dataset.i, true));
    });
    const tol = (c.tolerance || []).map((t) =>
      `<div class="${t.ok ? "good" : "bad"}">${t.ok ? "✓" : "✗"} ISO 10110 ${esc(t.code)}: ${t.counted} counted, ` +
      `area ${num(t.area_mm2, 3)} of ${num(t.allowed_area_mm2, 3)} mm²${t.reason ? " — " + esc(t.reason) : ""}</div>`).join("");
    $("tolerance").innerHTML = (c.threshold !== undefined && c.threshold !== null ? `threshold ${num(c.threshold, 4)}` : "") + tol;
  }

  function highlight(i) {
    document.querySelectorAll("#defect-table tbody tr").forEach((tr) => tr.classList.toggle("sel", +tr.dataset.i === i));
    document.querySelectorAll("#overlay [data-i]").forEach((el) => el.classList.toggle("sel", +el.dataset.i === i));
  }

  function select(i, zoomTo) {
    S.selected = S.selected === i && !zoomTo ? -1 : i;
    highlight(S.selected);
    const d = S.shown && (S.shown.content.defects || [])[i];
    const row = document.querySelector(`#defect-table tbody tr[data-i="${i}"]`);
    if (row) row.scrollIntoView({ block: "nearest" });
    if (zoomTo && d && d.bbox_px) {
      const [t, l, b, r] = d.bbox_px;
      const [h, w] = S.shown.content.image_shape;
      const img = $("img");
      const kx = img.naturalWidth / w, ky = img.naturalHeight / h;
      const stage = $("stage").getBoundingClientRect();
      const size = Math.max((r - l) * kx, (b - t) * ky, 8);
      const scale = Math.min(12, Math.max(Z.fit * 2, 0.35 * Math.min(stage.width, stage.height) / size));
      const cx = (l + r) / 2 * kx, cy = (t + b) / 2 * ky;
      setZoom(scale, stage.width / 2 - cx * scale, stage.height / 2 - cy * scale);
    }
  }

  $("ack").addEventListener("click", async () => {
    if (!S.shown) return;
    const r = await act("acknowledge", () => api("POST", `/api/v1/results/${S.shown.job_id}/acknowledge`));
    if (r) { S.shown = r; $("ack").hidden = true; $("ack-info").textContent = `acknowledged by ${r.acknowledged_by}`; }
  });

  // ------------------------------------------------------------------ zoom and pan
  const Z = { s: 1, x: 0, y: 0, fit: 1 };
  function setZoom(s, x, y) {
    Z.s = s; Z.x = x; Z.y = y;
    $("zoomable").style.transform = `translate(${x}px, ${y}px) scale(${s})`;
    $("zoom-level").textContent = Math.round(100 * s / Z.fit) + "%";
    labelSize();
  }
  /** Defect numbers stay 16 screen px whatever the zoom (the outlines scale, text should not). */
  function labelSize() {
    const img = $("img"), shape = S.shown && S.shown.content && S.shown.content.image_shape;
    if (!shape || !img.naturalWidth) return;
    const px = Z.s * img.naturalWidth / shape[1];   // screen px per score pixel
    document.querySelectorAll("#overlay text").forEach((t) => {
      t.style.fontSize = (16 / px) + "px";
      t.style.strokeWidth = (3 / px) + "px";
    });
  }
  function fit() {
    const img = $("img");
    if (!img.naturalWidth) return;
    const r = $("stage").getBoundingClientRect();
    const s = Math.min(r.width / img.naturalWidth, r.height / img.naturalHeight);
    Z.fit = s;
    setZoom(s, (r.width - img.naturalWidth * s) / 2, (r.height - img.naturalHeight * s) / 2);
  }
  function zoomAt(f, px, py) {
    const s = Math.min(Z.fit * 16, Math.max(Z.fit * 0.5, Z.s * f));
    const k = s / Z.s;
    setZoom(s, px - (px - Z.x) * k, py - (py - Z.y) * k);
  }
  const stageEl = $("stage");
  stageEl.addEventListener("wheel", (e) => {
    e.preventDefault();
    const r = stageEl.getBoundingClientRect();
    zoomAt(e.deltaY < 0 ? 1.25 : 0.8, e.clientX - r.left, e.clientY - r.top);
  }, { passive: false });
  let drag = null;
  stageEl.addEventListener("pointerdown", (e) => {
    if (e.target.closest && e.target.closest("rect.d")) return;
    drag = { x: e.clientX, y: e.clientY, zx: Z.x, zy: Z.y };
    stageEl.classList.add("dragging");
    stageEl.setPointerCapture(e.pointerId);
  });
  stageEl.addEventListener("pointermove", (e) => {
    if (drag) setZoom(Z.s, drag.zx + e.clientX - drag.x, drag.zy + e.clientY - drag.y);
  });
  const endDrag = () => { drag = null; stageEl.classList.remove("dragging"); };
  stageEl.addEventListener("pointerup", endDrag);
  stageEl.addEventListener("pointercancel", endDrag);
  stageEl.addEventListener("dblclick", fit);
  const centre = () => { const r = stageEl.getBoundingClientRect(); return [r.width / 2, r.height / 2]; };
  $("zoom-in").addEventListener("click", () => zoomAt(1.5, ...centre()));
  $("zoom-out").addEventListener("click", () => zoomAt(1 / 1.5, ...centre()));
  $("zoom-fit").addEventListener("click", fit);
  window.addEventListener("resize", fit);

  // ------------------------------------------------------------------ counters + trend
  async function refreshStats() {
    let s;
    try { s = await api("GET", "/api/v1/dashboard/stats?window=60"); } catch (_) { return; }
    $("c-parts").textContent = s.parts;
    $("c-ok").textContent = s.ok;
    $("c-nok").textContent = s.nok;
    $("c-err").textContent = s.errors;
    $("c-yield").textContent = s.yield === null ? "—" : (100 * s.yield).toFixed(1) + "%";
    $("ct-min").textContent = LfChart.fmt(s.cycle_s.min);
    $("ct-mean").textContent = LfChart.fmt(s.cycle_s.mean);
    $("ct-max").textContent = LfChart.fmt(s.cycle_s.max);
    LfChart.drawTrend($("ct-chart"), s.trend.map((p) => ({
      y: p.cycle_s, cls: p.verdict,
      title: `${p.part_id}: ${LfChart.fmt(p.cycle_s)} acquisition → result, ${LfChart.fmt(p.total_s)} trigger → result (${p.verdict})`,
    })), { label: "acquisition → result" });
  }

  // ------------------------------------------------------------------ filmstrip
  function filters() {
    const q = new URLSearchParams({ limit: "24" });
    if ($("f-verdict").value) q.set("verdict", $("f-verdict").value);
    if ($("f-part").value.trim()) q.set("part_id", $("f-part").value.trim());
    if ($("f-recipe").value) q.set("recipe_id", $("f-recipe").value);
    return q;
  }

  async function refreshFilm(more) {
    const q = filters();
    if (more && S.filmNext) q.set("before", S.filmNext);
    let data;
    try { data = await api("GET", "/api/v1/results?" + q); } catch (_) { return; }
    const items = data.items.filter((r) => r.result_state !== "Processing");
    S.film = more ? S.film.concat(items) : items;
    S.filmNext = data.next;
    renderFilm();
  }

  function renderFilm() {
    const strip = $("filmstrip");
    strip.innerHTML = "";
    if (!S.film.length) { strip.innerHTML = `<div class="muted empty">No results match</div>`; return; }
    S.film.forEach((r, i) => {
      const v = r.content && r.content.verdict;
      const d = document.createElement("div");
      d.className = "thumb " + (v || "fail");
      d.dataset.job = r.job_id;
      d.title = `${r.part_id} · ${r.recipe_id} · ${fmtTime(r.finished_at)}${r.content && r.content.reason ? "\n" + r.content.reason : ""}`;
      d.innerHTML = `<img alt=""><span class="vd">${esc(v || r.result_state)}</span><div class="cap">${esc(r.part_id)}</div>`;
      d.addEventListener("click", () => browse(i));
      strip.appendChild(d);
      if (r.content && r.content.artifacts && r.content.artifacts["score.png"]) {
        blobUrl(`/api/v1/results/${r.job_id}/artifacts/score.png`).then((u) => { d.firstChild.src = u; }, () => {});
      }
    });
    if (S.filmNext) {
      const more = document.createElement("button");
      more.className = "btn btn-sm"; more.textContent = "older…";
      more.addEventListener("click", () => refreshFilm(true));
      strip.appendChild(more);
    }
    markFilm();
  }

  function markFilm() {
    const job = S.shown && S.shown.job_id;
    document.querySelectorAll("#filmstrip .thumb").forEach((t) => t.classList.toggle("cur", t.dataset.job === job));
  }

  function browse(i) {
    if (i < 0 || i >= S.film.length) return;
    S.live = i === 0 && !filtersActive();
    $("live").hidden = S.live;
    showResult(S.film[i]);
    const el = document.querySelectorAll("#filmstrip .thumb")[i];
    if (el) el.scrollIntoView({ block: "nearest", inline: "nearest" });
  }
  const filmIndex = () => S.film.findIndex((r) => S.shown && r.job_id === S.shown.job_id);
  const filtersActive = () => !!($("f-verdict").value || $("f-part").value.trim() || $("f-recipe").value);
  $("film-prev").addEventListener("click", () => browse(filmIndex() + 1));
  $("film-next").addEventListener("click", () => browse(filmIndex() - 1));
  document.addEventListener("keydown", (e) => {
    if (e.target.matches("input, textarea, select")) return;
    if (e.key === "ArrowLeft") browse(filmIndex() + 1);
    if (e.key === "ArrowRight") browse(filmIndex() - 1);
  });
  $("live").addEventListener("click", async () => {
    $("f-verdict").value = ""; $("f-part").value = ""; $("f-recipe").value = "";
    S.live = true; $("live").hidden = true;
    await refreshFilm();
    if (S.film.length) showResult(S.film[0]);
  });
  let filterTimer = null;
  const refilter = () => { clearTimeout(filterTimer); filterTimer = setTimeout(() => refreshFilm(), 250); };
  ["f-verdict", "f-recipe"].forEach((id) => $(id).addEventListener("change", refilter));
  $("f-part").addEventListener("input", refilter);

  // ------------------------------------------------------------------ devices
  async function refreshDevices() {
    if (!S.token) return;
    let d;
    try { d = await api("GET", "/api/v1/dashboard/devices"); } catch (_) { return; }
    $("devices").innerHTML = d.items.map((x) => {
      const info = x.info ? Object.entries(x.info).map(([k, v]) => `${k}=${Array.isArray(v) ? v.join("×") : v}`).join("  ") : "";
      const cond = x.conditions.map((c) => esc(c.text)).join("; ");
      return `<li class="${x.status}" data-kind="${esc(x.kind)}"><span class="dot"></span><span class="name">${esc(x.label)}</span>` +
        `<span class="st">${esc(x.status)}</span><span class="info">${esc(x.driver || "not part of this station")}${info ? " · " + esc(info) : ""}${cond ? "<br>" + cond : ""}</span></li>`;
    }).join("");
    refreshWebhooks();
  }

  // Webhook outbox: per endpoint pending / delivered / dead; admins also see the dead letters.
  async function refreshWebhooks() {
    let w;
    try { w = await api("GET", "/api/v1/webhooks"); } catch (_) { return; }
    const box = $("webhooks");
    box.hidden = !w.items.length;
    if (!w.items.length) return;
    let dead = [];
    if (S.role === "admin" && w.items.some((x) => x.dead)) {
      try { dead = (await api("GET", "/api/v1/webhooks/deliveries?state=dead&limit=5")).items; } catch (_) { dead = []; }
    }
    box.innerHTML = "<b>Webhooks</b><ul>" + w.items.map((x) =>
      `<li data-endpoint="${esc(x.endpoint)}">${esc(x.endpoint)}: ${x.pending} pending · ${x.delivered} delivered · ` +
      `<span class="${x.dead ? "nok" : ""}" data-testid="webhook-dead">${x.dead} dead</span></li>`).join("") + "</ul>" +
      (dead.length ? "<div>Dead letters (latest): " + dead.map((d) =>
        `${esc(d.event_type)} ${esc(d.job_id || "")} → ${esc(d.last_error || "")} (${d.attempts}×)`).join("; ") + "</div>" : "");
  }

  // ------------------------------------------------------------------ event log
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
  function logEvent(e) {
    const tr = document.createElement("tr");
    tr.className = "ev-" + e.type + (e.type === "ResultReady" && e.data.verdict ? "-" + e.data.verdict : "");
    tr.innerHTML = `<td>${fmtTime(e.ts)}</td><td>${esc(e.type)}</td><td>${esc(summary(e))}</td>`;
    const tb = $("events");
    tb.insertBefore(tr, tb.firstChild);
    while (tb.children.length > MAX_LOG) tb.removeChild(tb.lastChild);
  }
  async function loadHistory() {
    let h;
    try { h = await api("GET", "/api/v1/events/recent"); } catch (_) { return; }
    $("events").innerHTML = "";
    h.items.slice(-MAX_LOG).forEach(logEvent);
    if (h.items.length) S.lastEventId = h.items[h.items.length - 1].id;
  }

  // ------------------------------------------------------------------ live stream (SSE over fetch)
  function stopStream() {
    if (S.stream) { S.stream.abort(); S.stream = null; }
    setConn(false);
  }
  function setConn(on) {
    $("conn").textContent = on ? "● live" : "● offline";
    $("conn").className = "conn " + (on ? "conn-on" : "conn-off");
  }

  async function startStream() {
    stopStream();
    const ctl = new AbortController();
    S.stream = ctl;
    let backoff = 500, first = true;
    while (!ctl.signal.aborted) {
      try {
        if (!first && S.lastEventId) {
          // A restarted daemon numbers its events from 1 again: a Last-Event-ID from the
          // old process would hide every new event. Its newest id tells.
          const h = await api("GET", "/api/v1/events/recent?after=0");
          const newest = h.items.length ? h.items[h.items.length - 1].id : 0;
          if (newest < S.lastEventId) { S.lastEventId = 0; toast("Station restarted", "info"); }
        }
        first = false;
        const headers = { Authorization: "Bearer " + S.token, Accept: "text/event-stream" };
        if (S.lastEventId) headers["Last-Event-ID"] = String(S.lastEventId);
        const res = await fetch("/api/v1/events?heartbeat_s=10", { headers, signal: ctl.signal });
        if (res.status === 401) { showLogin("Session no longer valid"); return; }
        if (!res.ok || !res.body) throw new Error("HTTP " + res.status);
        setConn(true); backoff = 500;
        const reader = res.body.getReader();
        const dec = new TextDecoder();
        let buf = "";
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buf += dec.decode(value, { stream: true });
          let k;
          while ((k = buf.indexOf("\n\n")) >= 0) {
            const chunk = buf.slice(0, k); buf = buf.slice(k + 2);
            const ev = parseSse(chunk);
            if (ev) handle(ev);
          }
        }
      } catch (err) {
        if (ctl.signal.aborted) return;
      }
      setConn(false);
      await new Promise((r) => setTimeout(r, backoff));
      backoff = Math.min(5000, backoff * 2);
      if (!ctl.signal.aborted) { refreshSystem(); refreshStats(); refreshFilm(); }
    }
  }

  function parseSse(chunk) {
    let id = null, type = "message", data = "";
    for (const line of chunk.split("\n")) {
      if (!line || line.startsWith(":")) continue;
      const c = line.indexOf(":");
      const f = c < 0 ? line : line.slice(0, c);
      const v = c < 0 ? "" : line.slice(c + 1).replace(/^ /, "");
      if (f === "id") id = parseInt(v, 10);
      else if (f === "event") type = v;
      else if (f === "data") data += (data ? "\n" : "") + v;
    }
    if (id === null && !data) return null;
    let parsed = {};
    try { parsed = data ? JSON.parse(data) : {}; } catch (_) { parsed = { text: data }; }
    return { id, type, data: parsed, ts: Date.now() / 1000 };
  }

  // In continuous mode results come faster than a screen is read: fetch one at a time and
  // skip to the newest, never queue up a backlog of images.
  let wantJob = null, fetching = false;
  async function showLatest(jobId) {
    wantJob = jobId;
    if (fetching) return;
    fetching = true;
    try {
      while (wantJob) {
        const id = wantJob; wantJob = null;
        try {
          const r = await api("GET", `/api/v1/results/${id}`);
          if (S.live) await showResult(r);
        } catch (_) { /* the next poll shows it */ }
      }
    } finally { fetching = false; }
  }

  let statsTimer = null;
  // Throttle, not debounce: in continuous mode results never pause long enough for a
  // debounce to fire, and the counters must still move.
  function soon(fn, ms) {
    if (statsTimer) return;
    statsTimer = setTimeout(() => { statsTimer = null; fn(); }, ms || 250);
  }

  async function handle(e) {
    if (e.id !== null) {
      if (e.id <= S.lastEventId) return;   // already seen (history replay after reconnect)
      S.lastEventId = e.id;
    }
    logEvent(e);
    const d = e.data;
    switch (e.type) {
      case "StateChanged":
        refreshSystem();
        if (d.new === "Error" || d.old === "Error") refreshDevices();
        break;
      case "AcquisitionDone":
        // The banner keeps the last verdict until the next one: the top bar shows the part
        // in the machine (in continuous mode the banner would otherwise never show a verdict).
        $("cur-part").textContent = d.part_id;
        break;
      case "ResultReady":
        soon(async () => { await refreshStats(); await refreshFilm(); markFilm(); });
        if (S.live) showLatest(d.job_id);
        break;
      case "RecipePrepareProgress":
        {
          const sum = S.recipes.find((r) => r.id === d.recipe_id);
          if (sum) sum.prepare = { state: "preparing", done: d.done, total: d.total, text: d.text };
          if (d.recipe_id === S.recipe) { renderTeach(); renderRecipeChip(); }
        }
        break;
      case "RecipePrepared":
        toast(`Recipe ${d.recipe_id} prepared`, "info");
        await refreshRecipes(); refreshSystem();
        break;
      case "RecipePrepareFailed":
        toast(`Preparing ${d.recipe_id} failed`, "", d.error);
        await refreshRecipes();
        break;
      case "TeachPartRequested":
        $("teach-ask").hidden = false;
        $("teach-ask-text").textContent = `Place ${d.what}, then continue. `;
        break;
      case "ConditionRaised":
        refreshSystem(); refreshDevices();
        break;
      case "PartPlaced":
        refreshSystem();
        break;
      case "LfgCalibrationProgress":
        calProgress({ state: "running", ...d });
        break;
      case "LfgCalibrated":
        toast("LFG calibrated", "info");
        refreshCalibration();
        break;
      case "LfgCalibrationFailed":
        calProgress({ state: "failed", error: d.error });
        toast("LFG calibration failed", "", d.error);
        break;
      default:
    }
  }

  // ------------------------------------------------------------------ simulator panel
  async function loadScenes() {
    if (S.mode !== "simulator") return;
    let data;
    try { data = await api("GET", "/api/v1/dashboard/scenes"); } catch (_) { return; }
    S.scenes = data.items.filter((s) => s.scene);
    $("sim-scene").innerHTML = S.scenes.map((s) =>
      `<option value="${esc(s.name)}">${esc(s.name)}</option>`).join("");
    const cur = S.system && S.system.simulator && S.system.simulator.name;
    if (cur && S.scenes.some((s) => s.name === cur)) $("sim-scene").value = cur;
    sceneChosen();
  }
  function sceneChosen() {
    const s = S.scenes.find((x) => x.name === $("sim-scene").value);
    if (!s) { $("sim-scene-desc").textContent = ""; return; }
    $("sim-scene-desc").textContent = `${s.description || ""} (${s.object || "?"}, ${s.defects} defect${s.defects === 1 ? "" : "s"})`;
    const pose = s.scene.pose || {};
    const sh = pose.shift_mm || [0, 0, 0], ti = pose.tilt_deg || [0, 0];
    $("sim-sx").value = sh[0] || 0; $("sim-sy").value = sh[1] || 0; $("sim-sz").value = sh[2] || 0;
    $("sim-tx").value = ti[0] || 0; $("sim-ty").value = ti[1] || 0;
  }
  $("sim-scene").addEventListener("change", sceneChosen);

  async function placePart() {
    const s = S.scenes.find((x) => x.name === $("sim-scene").value);
    if (!s) { toast("No scene selected"); return null; }
    const f = (id) => parseFloat($(id).value || "0") || 0;
    // The scene goes inline so its pose can differ from the file's; the name is kept.
    const scene = { ...s.scene, pose: { shift_mm: [f("sim-sx"), f("sim-sy"), f("sim-sz")], tilt_deg: [f("sim-tx"), f("sim-ty")] } };
    try {
      const info = await api("PUT", "/api/v1/sim/part", { scene });
      $("sim-msg").textContent = `Placed ${info.name}`;
      $("sim-msg").className = "msg small ok";
      await refreshSystem();
      return info;
    } catch (err) {
      $("sim-msg").textContent = `Refused (${err.status}): ${err.message}`;
      $("sim-msg").className = "msg small err";
      return null;
    }
  }
  $("sim-place").addEventListener("click", placePart);
  $("sim-place-run").addEventListener("click", async () => { if (await placePart()) await inspectOne(); });

  // ------------------------------------------------------------------ benchmark charts
  async function loadCharts() {
    let data;
    try { data = await api("GET", "/api/v1/dashboard/charts"); } catch (_) { data = { items: [] }; }
    $("tab-bench").hidden = data.items.length === 0;
    const box = $("charts");
    box.innerHTML = "";
    for (const c of data.items) {
      const fig = document.createElement("figure");
      fig.innerHTML = `<img alt="${esc(c.title)}"><figcaption>${esc(c.title)} · ${esc(c.name)}</figcaption>`;
      box.appendChild(fig);
      blobUrl(c.url).then((u) => { fig.firstChild.src = u; }, () => fig.remove());
      fig.addEventListener("click", () => {
        $("lightbox-img").src = fig.firstChild.src;
        $("lightbox-cap").textContent = fig.lastChild.textContent;
        $("lightbox").hidden = false;
      });
    }
  }

  $("lightbox").addEventListener("click", () => { $("lightbox").hidden = true; });
  document.addEventListener("keydown", (e) => { if (e.key === "Escape") $("lightbox").hidden = true; });

  // ------------------------------------------------------------------ tabs
  document.querySelectorAll(".tab").forEach((t) => t.addEventListener("click", () => {
    document.querySelectorAll(".tab").forEach((x) => x.classList.toggle("active", x === t));
    document.querySelectorAll(".tab-body").forEach((b) => b.classList.toggle("active", b.dataset.body === t.dataset.tab));
  }));

  // ------------------------------------------------------------------ go
  window.addEventListener("beforeunload", stopStream);
  if (S.token) login(S.token); else showLogin("");
})();
