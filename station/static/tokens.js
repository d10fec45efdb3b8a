/* The Tokens tab (admins): the API tokens with role, label, expiry and last use, a
   Revoke button each, and a form that issues a token (its secret is shown once, here,
   and never again — the station keeps only its SHA-256). The server decides; this
   module only calls GET/POST/DELETE /api/v1/tokens. */
import { api } from "./api.js";
import * as store from "./state.js";
import { $, act, esc, fmtTime } from "./ui.js";

const date = (t) => t ? new Date(t * 1000).toLocaleDateString() : "never";

export async function refreshTokens() {
  if (store.get("role") !== "admin") return;
  let data;
  try { data = await api("GET", "/api/v1/tokens"); } catch (_) { return; }
  const tb = $("tokens-table").querySelector("tbody");
  tb.innerHTML = data.items.map((t) =>
    `<tr data-id="${esc(t.id)}"><td>${esc(t.label || "—")}</td><td>${esc(t.role)}</td>` +
    `<td>${date(t.expires_at)}</td><td>${t.last_used_at ? fmtTime(t.last_used_at) : "—"}</td>` +
    `<td><button class="btn btn-sm btn-stop" data-revoke="${esc(t.id)}" title="Revoke ${esc(t.id)}: refused from the next request on">Revoke</button></td></tr>`).join("");
  $("tokens-empty").hidden = data.items.length > 0;
  tb.querySelectorAll("[data-revoke]").forEach((b) => b.addEventListener("click", async () => {
    if (await act("revoke token", () => api("DELETE", `/api/v1/tokens/${b.dataset.revoke}`))) refreshTokens();
  }));
}

async function createToken(e) {
  e.preventDefault();
  const label = $("token-label").value.trim();
  const days = parseFloat($("token-days").value || "0");
  const body = { role: $("token-role").value, label: label || null };
  if (days > 0) body.expires_in_s = days * 86400;
  const r = await act("create token", () => api("POST", "/api/v1/tokens", body));
  if (!r) return;
  $("token-new").hidden = false;
  $("token-secret").textContent = r.token;
  $("token-label").value = "";
  refreshTokens();
}

export function init() {
  store.subscribe("role", refreshTokens);
  $("token-form").addEventListener("submit", createToken);
  document.querySelector('.tab[data-tab="tokens"]').addEventListener("click", refreshTokens);
}
