/* The live event stream: the server-sent events of /api/v1/events, read with fetch()
   because EventSource cannot send an Authorization header, and parsed here (same wire
   format). Reconnects with Last-Event-ID and a growing back-off; hands each event the
   page has not seen yet to onEvent, once.

   Design choice: this module knows the wire, not the panels — what an event does to
   the page is the entry module's dispatch (app.js). */
import { api, authHeaders } from "./api.js";
import { $, toast } from "./ui.js";

let running = null;      // the AbortController of the stream being read
let lastEventId = 0;     // the newest event the page has (from the history or the stream)

/** The page has everything up to event `id` (the history it just loaded). */
export function seenUpTo(id) { lastEventId = id; }

export function stop() {
  if (running) { running.abort(); running = null; }
  setConn(false);
}

function setConn(on) {
  $("conn").textContent = on ? "● live" : "● offline";
  $("conn").className = "conn " + (on ? "conn-on" : "conn-off");
}

/** Read the stream until stop(): onEvent(e) per new event, onReconnect() after a drop
    (to repair what a missed beat left behind), onUnauthorized(message) on a 401. */
export async function start({ onEvent, onReconnect, onUnauthorized }) {
  stop();
  const ctl = new AbortController();
  running = ctl;
  let backoff = 500, first = true;
  while (!ctl.signal.aborted) {
    try {
      if (!first && lastEventId) {
        // A restarted daemon numbers its events from 1 again: a Last-Event-ID from the
        // old process would hide every new event. Its newest id tells.
        const h = await api("GET", "/api/v1/events/recent?after=0");
        const newest = h.items.length ? h.items[h.items.length - 1].id : 0;
        if (newest < lastEventId) { lastEventId = 0; toast("Station restarted", "info"); }
      }
      first = false;
      const headers = { ...authHeaders(), Accept: "text/event-stream" };
      if (lastEventId) headers["Last-Event-ID"] = String(lastEventId);
      const res = await fetch("/api/v1/events?heartbeat_s=10", { headers, signal: ctl.signal });
      if (res.status === 401) { onUnauthorized("Session no longer valid"); return; }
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
          if (ev && fresh(ev)) onEvent(ev);
        }
      }
    } catch (err) {
      if (ctl.signal.aborted) return;
    }
    setConn(false);
    await new Promise((r) => setTimeout(r, backoff));
    backoff = Math.min(5000, backoff * 2);
    if (!ctl.signal.aborted) onReconnect();
  }
}

/** False for an event already seen (the history replayed after a reconnect). */
function fresh(e) {
  if (e.id === null) return true;
  if (e.id <= lastEventId) return false;
  lastEventId = e.id;
  return true;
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
