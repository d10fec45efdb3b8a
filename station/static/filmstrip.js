/* The filmstrip of recent results: thumbnails newest first, filtered by verdict, part id
   and recipe, paged with "older…"; browsing (click, ◀ ▶, ← →) shows an older result and
   leaves live mode until "Back to live".

   Private state: the results on the strip and the cursor of the next page. It follows the
   store's `shown` (the thumbnail on screen is marked) and `live` (the Back-to-live button
   shows while the page does not follow new results). */
import { api, blobUrl } from "./api.js";
import * as store from "./state.js";
import { $, esc, fmtTime } from "./ui.js";
import { showResult } from "./verdict.js";

let film = [], filmNext = null;

/** The newest result on the strip, or undefined. */
export function newest() { return film[0]; }

function filters() {
  const q = new URLSearchParams({ limit: "24" });
  if ($("f-verdict").value) q.set("verdict", $("f-verdict").value);
  if ($("f-part").value.trim()) q.set("part_id", $("f-part").value.trim());
  if ($("f-recipe").value) q.set("recipe_id", $("f-recipe").value);
  return q;
}

export async function refreshFilm(more) {
  const q = filters();
  if (more && filmNext) q.set("before", filmNext);
  let data;
  try { data = await api("GET", "/api/v1/results?" + q); } catch (_) { return; }
  const items = data.items.filter((r) => r.result_state !== "Processing");
  film = more ? film.concat(items) : items;
  filmNext = data.next;
  renderFilm();
}

function renderFilm() {
  const strip = $("filmstrip");
  strip.innerHTML = "";
  if (!film.length) { strip.innerHTML = `<div class="muted empty">No results match</div>`; return; }
  film.forEach((r, i) => {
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
  if (filmNext) {
    const more = document.createElement("button");
    more.className = "btn btn-sm"; more.textContent = "older…";
    more.addEventListener("click", () => refreshFilm(true));
    strip.appendChild(more);
  }
  markFilm();
}

/** Mark the thumbnail of the result on screen. */
export function markFilm() {
  const shown = store.get("shown");
  const job = shown && shown.job_id;
  document.querySelectorAll("#filmstrip .thumb").forEach((t) => t.classList.toggle("cur", t.dataset.job === job));
}

const filtersActive = () => !!($("f-verdict").value || $("f-part").value.trim() || $("f-recipe").value);

function browse(i) {
  if (i < 0 || i >= film.length) return;
  store.set({ live: i === 0 && !filtersActive() });
  showResult(film[i]);
  const el = document.querySelectorAll("#filmstrip .thumb")[i];
  if (el) el.scrollIntoView({ block: "nearest", inline: "nearest" });
}

function filmIndex() {
  const shown = store.get("shown");
  return film.findIndex((r) => shown && r.job_id === shown.job_id);
}

export function init() {
  store.subscribe("shown", markFilm);
  store.subscribe("live", ({ live }) => { $("live").hidden = live; });
  $("film-prev").addEventListener("click", () => browse(filmIndex() + 1));
  $("film-next").addEventListener("click", () => browse(filmIndex() - 1));
  document.addEventListener("keydown", (e) => {
    if (e.target.matches("input, textarea, select")) return;
    if (e.key === "ArrowLeft") browse(filmIndex() + 1);
    if (e.key === "ArrowRight") browse(filmIndex() - 1);
  });
  $("live").addEventListener("click", async () => {
    $("f-verdict").value = ""; $("f-part").value = ""; $("f-recipe").value = "";
    store.set({ live: true });
    await refreshFilm();
    if (film.length) showResult(film[0]);
  });
  let filterTimer = null;
  const refilter = () => { clearTimeout(filterTimer); filterTimer = setTimeout(() => refreshFilm(), 250); };
  ["f-verdict", "f-recipe"].forEach((id) => $(id).addEventListener("change", refilter));
  $("f-part").addEventListener("input", refilter);
}
