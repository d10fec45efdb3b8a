/* The inspection image: the score image with the defect outlines over it, the defect
   table beside it (hover highlights, a click zooms onto the defect), the tolerance codes,
   and zoom and pan (wheel, drag, buttons, double-click to fit).

   Private state: the zoom (Z) and the selected defect; the result it draws is the store's
   `shown`, so an image that arrives after a newer result is dropped. */
import { blobUrl } from "./api.js";
import { classCell, classLegend, classOf } from "./optics.js";
import * as store from "./state.js";
import { $, esc, num } from "./ui.js";

const Z = { s: 1, x: 0, y: 0, fit: 1 };
let selected = -1;

/** Show the image of result r and its outlines (after the download, bounded). */
export async function showImage(r) {
  const c = r.content || {};
  const img = $("img");
  const has = c.artifacts && c.artifacts["score.png"];
  $("img-empty").hidden = !!has;
  img.hidden = !has;
  $("overlay").innerHTML = "";
  if (!has) { $("img-caption").textContent = ""; $("scalebar").hidden = true; return; }
  let url;
  try { url = await blobUrl(`/api/v1/results/${r.job_id}/artifacts/score.png`); }
  catch (err) { $("img-empty").hidden = false; $("img-empty").textContent = "Image expired"; img.hidden = true; return; }
  if (store.get("shown") !== r) return;      // a newer result arrived meanwhile
  if (img.src !== url || !img.complete) {
    // Setting the same src again fires no load event: only wait for a real load, bounded.
    await new Promise((ok) => {
      const t = setTimeout(ok, 5000);
      img.onload = img.onerror = () => { clearTimeout(t); ok(); };
      img.src = url;
    });
  }
  if (store.get("shown") !== r) return;
  const [h, w] = c.image_shape || [img.naturalHeight, img.naturalWidth];
  $("img-caption").textContent = `${w} × ${h} px · ${(r.content.recipe || {}).method || ""} score · y up`;
  legend(c);
  drawOverlay(c, w, h);
  fit();
}

function drawOverlay(c, w, h) {
  const svg = $("overlay");
  svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
  const img = $("img");
  svg.style.width = img.naturalWidth + "px"; svg.style.height = img.naturalHeight + "px";
  // The score PNG is drawn y up (row 0, the smallest y, at the bottom): flip the boxes.
  // One number per outline, 1-based as in the table and the reason (the PNG has none).
  svg.innerHTML = axes(c.image_extent_mm, w, h) + (c.defects || []).map((d, i) => {
    const [t, l, b, r] = d.bbox_px || [0, 0, 0, 0];
    const pad = 0.6, top = h - 1 - b;
    const cls = classOf(d);
    return `<rect class="d" data-i="${i}" data-class="${cls}" x="${l - pad}" y="${top - pad}" width="${r - l + 2 * pad}" height="${b - t + 2 * pad}" rx="0.6"/>` +
      `<text data-i="${i}" data-class="${cls}" x="${r + pad + 0.3}" y="${top - pad}" dominant-baseline="hanging">${i + 1}</text>`;
  }).join("");
  labelSize();
  svg.querySelectorAll("rect.d").forEach((el) => {
    el.addEventListener("mouseenter", () => highlight(+el.dataset.i));
    el.addEventListener("mouseleave", () => highlight(selected));
    el.addEventListener("click", (e) => { e.stopPropagation(); select(+el.dataset.i, false); });
  });
}

/** A step of 1, 2 or 5 × 10^k giving about n intervals over span. */
function niceStep(span, n) {
  const raw = span / n, p = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((k) => k * p).find((v) => v >= raw) || raw;
}

/** mm ticks along the image's bottom (x) and left (y, up) edges, inside the image. */
function axes(ext, w, h) {
  if (!ext || ext.length !== 4) return "";
  const [x0, x1, y0, y1] = ext;
  const X = (x) => (x - x0) / (x1 - x0) * w, Y = (y) => (y1 - y) / (y1 - y0) * h;
  const out = [];
  const sx = niceStep(x1 - x0, 5), sy = niceStep(y1 - y0, 5);
  for (let x = Math.ceil(x0 / sx) * sx; x <= x1; x += sx) {
    out.push(`<line class="tick" x1="${X(x)}" y1="${h}" x2="${X(x)}" y2="${h - 0.04 * h}"/>` +
      `<text class="ax" x="${X(x)}" y="${h - 0.05 * h}" text-anchor="middle">${+x.toFixed(3)}</text>`);
  }
  for (let y = Math.ceil(y0 / sy) * sy; y <= y1; y += sy) {
    out.push(`<line class="tick" x1="0" y1="${Y(y)}" x2="${0.04 * w}" y2="${Y(y)}"/>` +
      `<text class="ax" x="${0.05 * w}" y="${Y(y)}" dominant-baseline="middle">${+y.toFixed(3)}</text>`);
  }
  return `<g class="axes" data-testid="image-axes">${out.join("")}</g>`;
}

/** The scale bar: a round number of mm about 90 screen px long at the current zoom. */
function scaleBar() {
  const bar = $("scalebar"), shown = store.get("shown"), img = $("img");
  const c = shown && shown.content, ext = c && c.image_extent_mm;
  if (!ext || !img.naturalWidth || img.hidden) { bar.hidden = true; return; }
  const pxPerMm = Z.s * img.naturalWidth / (ext[1] - ext[0]);
  const want = 90 / pxPerMm, p = Math.pow(10, Math.floor(Math.log10(want)));
  const mm = [5, 2, 1].map((k) => k * p).find((v) => v <= want * 1.2) || p;
  bar.hidden = false;
  bar.querySelector("i").style.width = (mm * pxPerMm) + "px";
  bar.querySelector("span").textContent = `${+mm.toFixed(3)} mm`;
}

/** The legend: score ÷ threshold on the fixed map (threshold in its middle), or, for a
    result without a threshold scale, the image's own range. */
function legend(c) {
  const fixed = !!(c.image_scale && c.image_scale.kind === "score/threshold");
  $("legend-fixed").hidden = !fixed;
  $("legend-own").hidden = fixed;
  if (fixed) $("legend-max").textContent = `${c.image_scale.max}× thr`;
  $("legend-thr").textContent = c.threshold !== undefined && c.threshold !== null
    ? `threshold ${num(c.threshold, 4)}` : "threshold";
}

/** The defect table and the tolerance codes of result content c (clears the selection). */
export function showDefects(c) {
  selected = -1;
  const defects = c.defects || [];
  const failing = new Set();
  // A tolerance code that failed names the defects it counted: mark their grades.
  (c.tolerance || []).forEach((t) => { if (t.ok === false) (t.defects || []).forEach((i) => failing.add(i)); });
  $("defect-count").textContent = defects.length;
  $("defect-count").className = "chip " + (defects.length ? "chip-nok" : "chip-ok");
  $("defect-empty").hidden = defects.length > 0;
  classLegend(c);
  const tb = $("defect-table").querySelector("tbody");
  tb.innerHTML = defects.map((d, i) => {
    const [x, y] = d.center_mm || [null, null];
    return `<tr data-i="${i}"><td>${i + 1}</td>${classCell(d)}<td>${num(x, 2)}</td><td>${num(y, 2)}</td>` +
      `<td>${num(d.area_mm2, 3)}</td><td class="${failing.has(i) ? "fail" : ""}">${num(d.grade_mm, 3)}</td>` +
      `<td>${num(d.score, 3)}</td><td>${num(d.score_ratio, 1)}</td></tr>`;
  }).join("");
  tb.querySelectorAll("tr").forEach((tr) => {
    tr.addEventListener("mouseenter", () => highlight(+tr.dataset.i));
    tr.addEventListener("mouseleave", () => highlight(selected));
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
  selected = selected === i && !zoomTo ? -1 : i;
  highlight(selected);
  const shown = store.get("shown");
  const d = shown && (shown.content.defects || [])[i];
  const row = document.querySelector(`#defect-table tbody tr[data-i="${i}"]`);
  if (row) row.scrollIntoView({ block: "nearest" });
  if (zoomTo && d && d.bbox_px) {
    const [h, w] = shown.content.image_shape;
    const [t0, l, b0, r] = d.bbox_px;
    const t = h - 1 - b0, b = h - 1 - t0;   // y up on screen
    const img = $("img");
    const kx = img.naturalWidth / w, ky = img.naturalHeight / h;
    const stage = $("stage").getBoundingClientRect();
    const size = Math.max((r - l) * kx, (b - t) * ky, 8);
    const scale = Math.min(12, Math.max(Z.fit * 2, 0.35 * Math.min(stage.width, stage.height) / size));
    const cx = (l + r) / 2 * kx, cy = (t + b) / 2 * ky;
    setZoom(scale, stage.width / 2 - cx * scale, stage.height / 2 - cy * scale);
  }
}

// ------------------------------------------------------------------ zoom and pan
function setZoom(s, x, y) {
  Z.s = s; Z.x = x; Z.y = y;
  $("zoomable").style.transform = `translate(${x}px, ${y}px) scale(${s})`;
  $("zoom-level").textContent = Math.round(100 * s / Z.fit) + "%";
  labelSize();
  scaleBar();
}

/** Defect numbers stay 16 screen px whatever the zoom (the outlines scale, text should not). */
function labelSize() {
  const img = $("img"), shown = store.get("shown");
  const shape = shown && shown.content && shown.content.image_shape;
  if (!shape || !img.naturalWidth) return;
  const px = Z.s * img.naturalWidth / shape[1];   // screen px per score pixel
  document.querySelectorAll("#overlay text").forEach((t) => {
    t.style.fontSize = ((t.classList.contains("ax") ? 12 : 16) / px) + "px";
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

export function init() {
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
}
