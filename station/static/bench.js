/* The Charts tab: the PNG charts the evaluation wrote (bench/out, docs), listed by
   GET /api/v1/dashboard/charts; hidden when there are none. A click opens one in the
   lightbox; a click or Escape closes it. */
import { api, blobUrl } from "./api.js";
import { $, esc } from "./ui.js";

export async function loadCharts() {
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

export function init() {
  $("lightbox").addEventListener("click", () => { $("lightbox").hidden = true; });
  document.addEventListener("keydown", (e) => { if (e.key === "Escape") $("lightbox").hidden = true; });
}
