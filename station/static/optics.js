/* What the part is (issue 24): each defect's class — a colour and an icon per class in the
   defect table, on the outlines and in the class legend — and the lens panel with the
   part's optics figures, their tolerance verdict and the power map (an artifact image,
   fetched with the token, opened from the panel's button).

   Pure functions of the result content, except showOptics, which fills #optics. */
import { blobUrl } from "./api.js";
import * as store from "./state.js";
import { $, esc, num } from "./ui.js";

export const CLASSES = ["bubble", "inclusion", "scratch", "shape", "unknown"];
const ICON = { bubble: "○", inclusion: "●", scratch: "╱", shape: "◇", unknown: "?" };

/** A defect's class (one of CLASSES; "unknown" where the result has none). */
export function classOf(d) { return CLASSES.includes(d && d.class) ? d.class : "unknown"; }

/** The icon of a class. */
export function classIcon(c) { return ICON[c] || ICON.unknown; }

/** The defect table's class cell: icon and name, the deciding signature as the tooltip. */
export function classCell(d) {
  const c = classOf(d);
  const sig = Object.entries(d.signature || {}).map(([k, v]) => `${k} ${v}`).join(", ");
  return `<td class="cls cls-${c}" data-class="${c}" title="${esc(sig)}">` +
    `<span class="cls-icon">${classIcon(c)}</span> ${c}</td>`;
}

/** The class legend under the image: the classes of this result with their counts. */
export function classLegend(c) {
  const counts = {};
  (c.defects || []).forEach((d) => { const k = classOf(d); counts[k] = (counts[k] || 0) + 1; });
  const present = CLASSES.filter((k) => counts[k]);
  const el = $("class-legend");
  el.hidden = !present.length;
  el.innerHTML = present.map((k) => `<span class="cls-${k}" data-class="${k}">` +
    `<span class="cls-icon">${classIcon(k)}</span> ${k} ${counts[k]}</span>`).join("");
}

function cell(key, label, value, title) {
  return `<div data-key="${key}"${title ? ` title="${esc(title)}"` : ""}><span class="k">${label}</span>` +
    `<span class="v">${value}</span></div>`;
}

/** The lens panel of result r: figures, tolerance verdict, the power map button. */
export function showOptics(r) {
  const c = r.content || {}, o = c.optics;
  $("optics").hidden = !o;
  $("power-modal").hidden = true;
  if (!o) return;
  const dec = o.decenter_mm || [null, null], tilt = o.tilt_deg || [null, null];
  const decLen = dec[0] === null ? null : Math.hypot(dec[0], dec[1]);
  const sigma = (o.sigma || {}).focal_mm;
  const cells = [
    cell("focal_mm", "f", `${num(o.focal_mm, 3)} mm`, sigma ? `focal length, fit 1σ ${num(sigma, 4)} mm` : "focal length"),
    cell("power_dpt", "power", `${num(o.power_dpt, 3)} dpt`),
  ];
  if (o.nominal_focal_mm !== undefined) {
    cells.push(cell("power_error_pct", "Δpower",
      `${o.power_error_pct >= 0 ? "+" : ""}${num(o.power_error_pct, 2)} % (±${num(o.focal_tol_pct, 2)} %)`,
      `power error against the nominal focal length ${num(o.nominal_focal_mm, 3)} mm; tolerance ±${o.focal_tol_pct} %`));
  }
  cells.push(cell("decenter_mm", "decentred",
    `${num(decLen, 3)} mm` + (o.decenter_tol_mm !== undefined ? ` (≤${num(o.decenter_tol_mm, 3)})` : ""),
    `decentration (x, y) = (${num(dec[0], 3)}, ${num(dec[1], 3)}) mm`));
  cells.push(cell("tilt_deg", "tilt", `${num(tilt[0], 2)}°, ${num(tilt[1], 2)}°`, "prism deviation (x, y)"));
  cells.push(cell("residual_rms_mrad", "residual", `${num(o.residual_rms_mrad, 3)} mrad`, "RMS residual of the lens fit"));
  if (o.lot && o.lot.focal_sigma_mm) {
    cells.push(cell("lot", "lot σ(f)", `${num(o.lot.focal_sigma_mm, 4)} mm`, `teach lot of ${o.lot.n} parts`));
  }
  $("optics-grid").innerHTML = cells.join("");
  const judged = o.nominal_focal_mm !== undefined || o.decenter_tol_mm !== undefined;
  const chip = $("optics-verdict");
  chip.textContent = !judged ? "measured" : o.ok ? "in tolerance" : "out of tolerance";
  chip.className = "chip " + (!judged ? "" : o.ok ? "chip-ok" : "chip-nok");
  $("power-map-btn").hidden = !(c.artifacts && c.artifacts["power.png"]);
  $("power-map-btn").textContent = "Power map";
}

/** Open the shown result's power map (fetched with the token) in the modal. */
async function openPowerMap() {
  const r = store.get("shown"), btn = $("power-map-btn");
  if (!r) return;
  let url;
  try { url = await blobUrl(`/api/v1/results/${r.job_id}/artifacts/power.png`); }
  catch (_) { btn.textContent = "Power map expired"; return; }
  if (store.get("shown") !== r) return;
  $("power-img").src = url;
  $("power-caption").textContent = `${r.part_id} · job ${r.job_id.slice(0, 8)}`;
  $("power-modal").hidden = false;
}

export function init() {
  $("power-map-btn").addEventListener("click", openPowerMap);
  const close = () => { $("power-modal").hidden = true; };
  $("power-close").addEventListener("click", close);
  $("power-modal").addEventListener("click", (e) => { if (e.target === $("power-modal")) close(); });
  document.addEventListener("keydown", (e) => { if (e.key === "Escape") close(); });
}
