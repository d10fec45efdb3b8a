/* The Simulator tab (simulator mode only): pick a scene, override its pose (shift, tilt),
   place it on the bench, optionally inspect it at once; shows the part on the bench and
   its true defects from the system state. Writes the store's `scenes` (the teach wizard
   offers them as reference parts). */
import { api } from "./api.js";
import * as store from "./state.js";
import { $, esc, num, toast } from "./ui.js";
import { inspectOne, refreshSystem } from "./system.js";

export async function loadScenes() {
  if (store.get("mode") !== "simulator") return;
  let data;
  try { data = await api("GET", "/api/v1/dashboard/scenes"); } catch (_) { return; }
  const scenes = data.items.filter((s) => s.scene);
  store.set({ scenes });
  $("sim-scene").innerHTML = scenes.map((s) =>
    `<option value="${esc(s.name)}">${esc(s.name)}</option>`).join("");
  const sys = store.get("system");
  const cur = sys && sys.simulator && sys.simulator.name;
  if (cur && scenes.some((s) => s.name === cur)) $("sim-scene").value = cur;
  sceneChosen();
}

const chosen = () => store.get("scenes").find((x) => x.name === $("sim-scene").value);

function sceneChosen() {
  const s = chosen();
  if (!s) { $("sim-scene-desc").textContent = ""; return; }
  $("sim-scene-desc").textContent = `${s.description || ""} (${s.object || "?"}, ${s.defects} defect${s.defects === 1 ? "" : "s"})`;
  const pose = s.scene.pose || {};
  const sh = pose.shift_mm || [0, 0, 0], ti = pose.tilt_deg || [0, 0];
  $("sim-sx").value = sh[0] || 0; $("sim-sy").value = sh[1] || 0; $("sim-sz").value = sh[2] || 0;
  $("sim-tx").value = ti[0] || 0; $("sim-ty").value = ti[1] || 0;
}

async function placePart() {
  const s = chosen();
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

function renderBench({ system: sys }) {
  if (!sys.simulator) return;
  $("sim-current").textContent = sys.simulator.name || "—";
  $("sim-truth").innerHTML = (sys.simulator.defects || []).map((d) =>
    `<li>${esc(d.name)} (${esc(d.kind)})${d.center_mm ? " at " + d.center_mm.map((v) => num(v, 2)).join(", ") + " mm" : ""}</li>`).join("");
}

export function init() {
  store.subscribe("system", renderBench);
  $("sim-scene").addEventListener("change", sceneChosen);
  $("sim-place").addEventListener("click", placePart);
  $("sim-place-run").addEventListener("click", async () => { if (await placePart()) await inspectOne(); });
}
