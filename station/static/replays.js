/* Replays on the dashboard (issue 16): progress and the confusion table of the newest
   replays (GET /api/v1/replays, admin). Hidden for other roles and when there are none.
   Polls on its own while the page is signed in and visible; a refusal never sends the
   page to the login (it only asks less often). */
import { authHeaders } from "./api.js";
import * as store from "./state.js";
import { $, esc } from "./ui.js";

let delay = 3000;

function row(r) {
  const p = r.progress || { done: 0, total: 0 };
  const pct = p.total ? Math.round((100 * p.done) / p.total) : 100;
  const c = r.confusion;
  const table = c ? ` · OK→NOK ${c.OK.NOK} · NOK→OK ${c.NOK.OK} · failed ${c.OK.failed + c.NOK.failed}` : "";
  const recipe = r.recipe ? `${esc(r.recipe.id)} v${esc(r.recipe.version)}` : "";
  return `<li data-testid="replay-${esc(r.replay_id)}"><span class="mono small">${esc(r.replay_id)}</span> ` +
    `${recipe} <b>${esc(r.state)}</b> <progress max="100" value="${pct}"></progress> ` +
    `${p.done}/${p.total}${table}${r.error ? " · " + esc(r.error) : ""}</li>`;
}

async function poll() {
  const box = $("replays-panel");
  if (store.get("signedIn") && !document.hidden && box) {
    try {
      const res = await fetch("/api/v1/replays?limit=5", { headers: authHeaders() });
      if (res.ok) {
        const items = (await res.json()).items || [];
        box.hidden = items.length === 0;
        $("replays").innerHTML = items.map(row).join("");
        delay = items.some((r) => r.state === "running") ? 1500 : 5000;
      } else {
        box.hidden = true;
        delay = 30000;  // not an admin (or logged out): ask rarely
      }
    } catch (_) { delay = 10000; }
  }
  setTimeout(poll, delay);
}

export function init() {
  setTimeout(poll, 1000);
}
