"""The issue-27 campaign's reproducers against a live ``station serve`` (part of ``make soak``).

    python -m bench.soak --hostile-only          # these checks alone
    python -m bench.soak ...                     # the kill -9 soak, then these

One station (simulator mode, Modbus PLC on a free port, raw acquisitions archived) runs
every reproducer while a second client samples ``GET /health`` every 20 ms; each check
gives one row of the summary table:

- a line token's open SSE stream, the token revoked: events received after the revoke
  (target 0) and the reconnect's status (401);
- 25 wrong tokens from 127.0.0.2, the admin token from 127.0.0.3 at the same time:
  the admin's success rate (target 100 %);
- Modbus FC 6 writes: a writable register (answer ok, value read back), a read-only one
  (exception 02, value unchanged), the CONTROL trigger edge (one job): answers = effects;
- OPC UA (Basic256Sha256 Sign&Encrypt, two trusted client certificates, the password a
  station token): a line token's open session, the token revoked over REST: method calls
  that still succeed (target 0), a new session with it (refused), ``opcua.session.close``
  in the audit;
- 25 wrong passwords from client certificate A while B logs in with the admin token 20
  times: B's success rate (target 100 %);
- 1 000 idle TCP connections to the OPC UA port (the shipped ``max_connections`` and
  ``handshake_timeout_s``), then a real secure session: it must succeed;
- a flood of allowed large scene bodies (62 defects) and oversized ones (120 000
  defects, 422) from 4 threads: ``/health`` p99 (target < 100 ms);
- 4 replays at once: accepted / refused 429, failed (target 0), ``/health`` p99;
- a full disk: ``var/`` on a 24 MB tmpfs (root only; otherwise the row says it did not
  run) filled up: the 507 answer, the ``storage_full`` condition and the state Error,
  then the filler removed: back to Ready by itself and a job completes.

``--only opcua`` (comma-separated name prefixes) runs a subset.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import yaml

__all__ = ["run_hostile"]


class HealthProbe(threading.Thread):
    """``GET /health`` every 20 ms; :meth:`p99` of the latencies since :meth:`mark`."""

    def __init__(self, base: str) -> None:
        super().__init__(daemon=True)
        self.base, self.stop = base, threading.Event()
        self.samples: list[tuple[float, float]] = []

    def run(self) -> None:
        with httpx.Client(base_url=self.base, timeout=5) as c:
            while not self.stop.is_set():
                t0 = time.perf_counter()
                try:
                    c.get("/health")
                    self.samples.append((time.monotonic(), time.perf_counter() - t0))
                except httpx.HTTPError:
                    self.samples.append((time.monotonic(), 5.0))
                time.sleep(0.02)

    def p99_ms(self, since: float) -> tuple[float, int]:
        xs = sorted(d for t, d in self.samples if t >= since)
        if not xs:
            return float("nan"), 0
        return round(xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1000, 1), len(xs)


def _job(c: httpx.Client, part: str) -> str | None:
    r = c.post("/api/v1/jobs", json={"part_id": part, "recipe_id": "soak"})
    return r.json()["job_id"] if r.status_code == 202 else None


def _wait_final(c: httpx.Client, job_id: str, timeout_s: float = 120) -> str:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        state = c.get(f"/api/v1/results/{job_id}").json().get("result_state")
        if state != "Processing":
            return str(state)
        time.sleep(0.1)
    return "Processing"


def _revocation(c: httpx.Client, base: str) -> dict[str, Any]:
    tok = c.post("/api/v1/tokens", json={"role": "line", "label": "soak-sse"}).json()
    head = {"Authorization": f"Bearer {tok['token']}"}
    after, revoked_at = [0], [float("inf")]
    ended = threading.Event()

    def follow() -> None:
        with contextlib.suppress(httpx.HTTPError), httpx.stream(
                "GET", f"{base}/api/v1/events", headers=head, timeout=60) as r:
            for line in r.iter_lines():
                if line.startswith("data:") and time.monotonic() > revoked_at[0]:
                    after[0] += 1
        ended.set()

    t = threading.Thread(target=follow, daemon=True)
    t.start()
    time.sleep(1.0)
    c.delete(f"/api/v1/tokens/{tok['id']}")
    revoked_at[0] = time.monotonic()
    for i in range(5):  # events that a still-open stream would carry
        _job(c, f"revoke-{i}")
    ended.wait(20)
    again = httpx.get(f"{base}/api/v1/events", headers=head, timeout=5).status_code
    return {"events_after_revoke": after[0], "stream_ended": ended.is_set(),
            "reconnect_status": again}


def _lockout(base: str, admin: dict[str, str]) -> dict[str, Any]:
    def at(host: str) -> httpx.Client:
        return httpx.Client(base_url=base, timeout=10,
                            transport=httpx.HTTPTransport(local_address=host))

    ok = [0, 0]
    with at("127.0.0.2") as hmi, at("127.0.0.3") as adm:
        def burst() -> None:
            for _ in range(25):
                hmi.get("/api/v1/system", headers={"Authorization": "Bearer stale-hmi-token"})

        b = threading.Thread(target=burst)
        b.start()
        for _ in range(40):
            ok[1] += 1
            ok[0] += adm.get("/api/v1/system", headers=admin).status_code == 200
        b.join()
    return {"admin_success_pct": round(100 * ok[0] / ok[1], 1), "tries": ok[1]}


def _modbus(port: int, c: httpx.Client) -> dict[str, Any]:
    from pymodbus.client import ModbusTcpClient

    plc = ModbusTcpClient("127.0.0.1", port=port, timeout=5)
    plc.connect()
    checks = []
    try:
        w = plc.write_register(2, 4321, device_id=1)  # PART_ID high word: writable
        back = plc.read_holding_registers(2, count=1, device_id=1).registers[0]
        checks.append(not w.isError() and back == 4321)
        before = plc.read_holding_registers(13, count=1, device_id=1).registers[0]
        w = plc.write_register(13, 77, device_id=1)  # RESULT_SEQ: read-only
        after = plc.read_holding_registers(13, count=1, device_id=1).registers[0]
        checks.append(w.isError() and after == before)
        plc.write_register(2, 0, device_id=1)
        plc.write_register(1, 1, device_id=1)  # RECIPE_NO 1: the soak recipe
        n0 = len(c.get("/api/v1/results", params={"limit": 500}).json()["items"])
        w = plc.write_register(0, 1, device_id=1)  # CONTROL: TRIGGER edge via FC 6
        t0, n1 = time.monotonic(), n0
        while n1 == n0 and time.monotonic() - t0 < 10:
            time.sleep(0.2)
            n1 = len(c.get("/api/v1/results", params={"limit": 500}).json()["items"])
        plc.write_register(0, 0, device_id=1)
        time.sleep(0.5)  # a retried or repeated answer would add a second job by now
        n1 = len(c.get("/api/v1/results", params={"limit": 500}).json()["items"])
        checks.append(not w.isError() and n1 == n0 + 1)
    finally:
        plc.close()
    return {"fc6_answers_equal_effects": f"{sum(checks)}/{len(checks)}"}


def _scene_flood(c: httpx.Client, base: str, admin: dict[str, str]) -> dict[str, Any]:
    big = {"name": "flood", "object": {"kind": "lens", "diameter_mm": 12.0,
                                       "center_thickness_mm": 3.0, "front_radius_mm": 30.0,
                                       "back_radius_mm": -30.0, "ior": 1.5},
           "defects": [{"kind": "bubble", "center_mm": [0.1 * i - 3, 0.5, 0.0],
                        "radius_mm": 0.05} for i in range(62)]}
    huge = {**big, "defects": [{}] * 120_000}
    codes: dict[int, int] = {}

    def worker(k: int) -> None:
        with httpx.Client(base_url=base, headers=admin, timeout=30) as w:
            for i in range(10):
                r = w.put("/api/v1/sim/part", json={"scene": huge if (i + k) % 2 else big})
                codes[r.status_code] = codes.get(r.status_code, 0) + 1

    ts = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    c.put("/api/v1/sim/part", json={"scene": "soak-ok"})
    return {"answers": codes}


def _replays(c: httpx.Client, base: str, admin: dict[str, str]) -> dict[str, Any]:
    for i in range(6):  # parts in the archive to replay
        jid = _job(c, f"replay-{i}")
        if jid:
            _wait_final(c, jid)
    answers: list[httpx.Response] = []

    def start() -> None:
        with httpx.Client(base_url=base, headers=admin, timeout=120) as w:
            answers.append(w.post("/api/v1/replays", json={
                "recipe": "soak", "since": "2000-01-01", "workers": 2}))

    ts = [threading.Thread(target=start) for _ in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    ids = [r.json()["replay_id"] for r in answers if r.status_code == 202]
    states: dict[str, str] = {}
    t0 = time.monotonic()
    while ids and time.monotonic() - t0 < 600:
        states = {i: c.get(f"/api/v1/replays/{i}").json()["state"] for i in ids}
        if all(s in ("completed", "failed") for s in states.values()):
            break
        time.sleep(1)
    return {"accepted": len(ids), "refused_429": sum(r.status_code == 429 for r in answers),
            "retry_after": [r.headers.get("retry-after") for r in answers
                            if r.status_code == 429],
            "failed": sum(s == "failed" for s in states.values()),
            "unfinished": sum(s not in ("completed", "failed") for s in states.values())}


def _disk_full(c: httpx.Client, small: Path | None) -> dict[str, Any]:
    if small is None:
        return {"ran": False, "why": "no tmpfs (needs root and mount)"}
    filler = small / "filler.bin"
    with open(filler, "wb") as f:  # leave ~1 MB
        with contextlib.suppress(OSError):
            while True:
                f.write(b"\0" * (1 << 20))
                f.flush()
    with contextlib.suppress(OSError):
        os.truncate(filler, max(0, filler.stat().st_size - (1 << 20)))
    answer: dict[str, Any] = {}
    for i in range(200):
        r = c.post("/api/v1/jobs", json={"part_id": f"full-{i}", "recipe_id": "soak"})
        if r.status_code == 507:
            answer = {"status": 507, **r.json()["error"]}
            break
        time.sleep(0.1)
    sysdoc = c.get("/api/v1/system").json()
    cond = [x["text"] for x in sysdoc.get("conditions", []) if x["code"] == "storage_full"]
    state_full = sysdoc["state"]
    filler.unlink()
    t0 = time.monotonic()
    state_after = state_full
    while time.monotonic() - t0 < 60 and state_after == "Error":
        time.sleep(0.5)
        state_after = c.get("/api/v1/system").json()["state"]
    recovered_s = round(time.monotonic() - t0, 1)
    jid = _job(c, "after-full")
    return {"ran": True, "answer": answer.get("status"), "message": answer.get("message"),
            "condition": cond[0] if cond else None, "state_when_full": state_full,
            # the held result is stored then, so the first look may see its job still
            "state_after": state_after,
            "recovered_after_s": recovered_s,
            "job_after": _wait_final(c, jid) if jid else "refused"}


# ------------------------------------------------------------------ OPC UA
#: The soak's OPC UA client application URI (both client certificates are bound to it).
UA_CLIENT_URI = "urn:lfinspect:soak:opcua-client"
UA_SELECT = "VisionSystem.Station.SelectRecipe"


def _ua_certs(folder: Path, trusted: Path) -> dict[str, tuple[Path, Path]]:
    """Client certificates ``hmi`` (the stale-token client) and ``adm``, both trusted.
    Each its own subject: asyncua's trust store matches issuers by subject name."""
    import socket

    from station.line.opcua.certs import ensure_certificate

    trusted.mkdir(parents=True, exist_ok=True)
    out = {}
    for name in ("hmi", "adm"):
        cert, key = ensure_certificate(folder / name, name=f"soak-{name}",
                                       app_uri=UA_CLIENT_URI, client=True,
                                       hosts=["localhost", socket.gethostname()])
        shutil.copy(cert, trusted / cert.name)
        out[name] = (cert, key)
    return out


@contextlib.asynccontextmanager
async def _ua_session(endpoint: str, certs: tuple[Path, Path], password: str,
                      timeout_s: float = 30):
    """A secure asyncua session (Basic256Sha256 Sign&Encrypt, user ``soak``, the password
    a station token), as an HMI opens one; a failed close is no error of the caller's."""
    from asyncua import Client, ua
    from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

    from station.line.opcua import NS_URI

    # The client's own complaints about refused activations are this check's expected
    # outcome, not news (the station's log has its side).
    logging.getLogger("asyncua").setLevel(logging.CRITICAL)
    client = Client(endpoint, timeout=timeout_s, watchdog_intervall=timeout_s)
    client.application_uri = UA_CLIENT_URI
    await client.set_security(SecurityPolicyBasic256Sha256, str(certs[0]), str(certs[1]),
                              mode=ua.MessageSecurityMode.SignAndEncrypt)
    client.set_user("soak")
    client.set_password(password)
    await client.connect()
    try:
        client.ns = await client.get_namespace_index(NS_URI)
        yield client
    finally:
        with contextlib.suppress(Exception):
            await client.disconnect()


async def _ua_call(client: Any, path: str, *args: Any) -> bool:
    """Call method ``path``; True when it succeeded (any refusal or a gone session: False)."""
    from asyncua import ua

    obj, _ = path.rsplit(".", 1)
    try:
        await asyncio.wait_for(client.get_node(ua.NodeId(obj, client.ns)).call_method(
            ua.NodeId(path, client.ns), *args), 15)
        return True
    except Exception:  # BadUserAccessDenied, a closed session or channel, a timeout
        return False


async def _ua_login(endpoint: str, certs: tuple[Path, Path], password: str) -> bool:
    try:
        async with _ua_session(endpoint, certs, password, timeout_s=15) as ua_c:
            return await _ua_call(ua_c, UA_SELECT, "soak")
    except Exception:  # refused at activation, or the channel closed
        return False


def _ua_revocation(c: httpx.Client, endpoint: str, certs: tuple[Path, Path]) -> dict[str, Any]:
    tok = c.post("/api/v1/tokens", json={"role": "line", "label": "soak-opcua"}).json()

    async def run() -> dict[str, Any]:
        async with _ua_session(endpoint, certs, tok["token"]) as ua_c:
            before = await _ua_call(ua_c, UA_SELECT, "soak")  # allowed while it lives
            await asyncio.to_thread(c.delete, f"/api/v1/tokens/{tok['id']}")
            after = [await _ua_call(ua_c, UA_SELECT, "soak") for _ in range(10)]
        return {"call_before_revoke_ok": before, "calls_after_revoke": sum(after),
                "calls_tried": len(after),
                "new_session_with_revoked": await _ua_login(endpoint, certs, tok["token"])}

    out = asyncio.run(run())
    t0, actions = time.monotonic(), []
    while "opcua.session.close" not in actions and time.monotonic() - t0 < 15:
        actions = [a["action"] for a in c.get("/api/v1/audit", params={
            "target": tok["id"]}).json()["items"]]
        time.sleep(0.2)
    return {**out, "audit_session_close": "opcua.session.close" in actions}


def _ua_lockout(endpoint: str, certs: dict[str, tuple[Path, Path]],
                admin_token: str) -> dict[str, Any]:
    """Client certificate ``hmi`` retries a stale token 25 times (over the failure limit)
    while ``adm`` logs in with the admin token 20 times: ``adm``'s success rate."""

    async def run() -> dict[str, Any]:
        async def burst() -> list[bool]:
            return [await _ua_login(endpoint, certs["hmi"], "stale-hmi-token-0000")
                    for _ in range(25)]

        b = asyncio.create_task(burst())
        await asyncio.sleep(0.5)  # the burst under way first
        ok = [await _ua_login(endpoint, certs["adm"], admin_token) for _ in range(20)]
        stale = await b
        return {"admin_success_pct": round(100 * sum(ok) / len(ok), 1), "tries": len(ok),
                "stale_accepted": sum(stale),
                # the stale client is over its own limit now, even with the good token
                "hmi_with_admin_token": await _ua_login(endpoint, certs["hmi"], admin_token)}

    return asyncio.run(run())


def _ua_idle(endpoint: str, port: int, certs: tuple[Path, Path], admin_token: str,
             probe: HealthProbe) -> dict[str, Any]:
    """1 000 TCP connections that never say Hello, then a real secure session; the
    connections are held 5 s more. ``/health`` p99 also while they are only held (the
    row's own p99 includes opening them, 745 of which the server closes for newer ones)."""

    async def run() -> dict[str, Any]:
        idle: list[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = []
        refused = 0
        for _ in range(1000):
            try:
                idle.append(await asyncio.wait_for(
                    asyncio.open_connection("127.0.0.1", port), 10))
            except (OSError, TimeoutError):
                refused += 1
        t0 = time.monotonic()
        ok = await _ua_login(endpoint, certs, admin_token)
        took = round(time.monotonic() - t0, 2)
        held = time.monotonic()
        await asyncio.sleep(5.0)
        closed = sum(r.at_eof() for r, _ in idle)  # closed by the server by now
        p99_held, n_held = probe.p99_ms(held)
        for _, w in idle:
            w.close()
        return {"idle_opened": len(idle), "idle_refused": refused,
                "idle_closed_by_server": closed, "session_ok": ok, "session_s": took,
                "health_p99_ms_held": p99_held, "health_samples_held": n_held}

    return asyncio.run(run())


def _mount_small(where: Path) -> Path | None:
    where.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return None
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(where)],
                       capture_output=True)
    return where if r.returncode == 0 else None


def run_hostile(work: Path, base_config: Path, station_process: Any, admin_header: dict,
                free_port: Any, only: str | None = None) -> dict[str, Any]:
    """Every reproducer against one fresh station; a dict of results per check.

    ``only``: comma-separated prefixes of the reproducers' names to run (``opcua``: the
    three OPC UA ones); the others are left out of the results and of ``ok``.
    """
    cfg = yaml.safe_load(base_config.read_text())
    small = _mount_small(work / "small")
    cfg["var_dir"] = str((small or work) / "var-hostile")
    cfg["simulator"]["faults"] = {"rate": 0.0}
    # Kernels compiled before /ready: a first-job numba compile (it holds the GIL for
    # seconds) is not what the /health p99 of a reproducer should measure.
    cfg["warm_kernels"] = True
    cfg["webhooks"] = []
    cfg["store"] = {**cfg.get("store", {}), "save_raw": True, "free_space_check_s": 1,
                    "free_space_warn_mb": 8, "free_space_resume_mb": 4}
    cfg["auth"] = {"max_failures": 10, "failure_window_s": 60, "session_recheck_s": 1}
    mport = free_port()
    cfg["plc"] = {"modbus": {"enabled": True, "host": "127.0.0.1", "port": mport,
                             "recipe_numbers": {1: "soak"}}}
    oport = free_port()
    endpoint = f"opc.tcp://127.0.0.1:{oport}"
    # The shipped connection limit and handshake timeout (256, 10 s): what 1 000 idle
    # connections meet on a default install.
    cfg["opcua"] = {"enabled": True, "endpoint": endpoint}
    ua_certs = _ua_certs(work / "opcua-clients", Path(cfg["var_dir"]) / "opcua" / "pki" / "trusted")
    admin_token = admin_header["Authorization"].removeprefix("Bearer ")
    path = work / "station-hostile.yaml"
    path.write_text(yaml.safe_dump(cfg))
    st = station_process(path, work / "station-hostile.log")
    out: dict[str, Any] = {}
    try:
        st.wait_ready()
        probe = HealthProbe(st.base)
        probe.start()
        with httpx.Client(base_url=st.base, headers=admin_header, timeout=30) as c:
            c.post("/api/v1/recipes/soak/prepare", params={"wait": "true"})
            for name, fn in (
                    ("revocation_sse", lambda: _revocation(c, st.base)),
                    ("lockout_other_client", lambda: _lockout(st.base, admin_header)),
                    ("modbus_fc6", lambda: _modbus(mport, c)),
                    ("opcua_revocation", lambda: _ua_revocation(c, endpoint, ua_certs["adm"])),
                    ("opcua_lockout_other_client",
                     lambda: _ua_lockout(endpoint, ua_certs, admin_token)),
                    ("opcua_idle_connections",
                     lambda: _ua_idle(endpoint, oport, ua_certs["adm"], admin_token, probe)),
                    ("scene_flood", lambda: _scene_flood(c, st.base, admin_header)),
                    ("concurrent_replays", lambda: _replays(c, st.base, admin_header)),
                    ("disk_full", lambda: _disk_full(c, small))):
                if only and not any(name.startswith(p) for p in only.split(",")):
                    continue
                t0 = time.monotonic()
                try:
                    out[name] = fn()
                except Exception as exc:  # one reproducer failing must not hide the rest
                    out[name] = {"error": f"{type(exc).__name__}: {exc}"}
                p99, n = probe.p99_ms(t0)
                out[name]["health_p99_ms"], out[name]["health_samples"] = p99, n
                print(f"hostile {name}: {json.dumps(out[name], default=str)}", flush=True)
        probe.stop.set()
    finally:
        st.terminate()
        if small is not None:
            subprocess.run(["umount", "-l", str(small)], capture_output=True)
    out["ok"] = _ok(out)
    return out


#: Each reproducer's pass condition on its result (one left out by ``only`` is not checked).
_PASS: dict[str, Any] = {
    "revocation_sse": lambda v: (v.get("events_after_revoke") == 0
                                 and v.get("reconnect_status") == 401),
    "lockout_other_client": lambda v: v.get("admin_success_pct") == 100.0,
    "modbus_fc6": lambda v: v.get("fc6_answers_equal_effects") == "3/3",
    "opcua_revocation": lambda v: (v.get("call_before_revoke_ok") is True
                                   and v.get("calls_after_revoke") == 0
                                   and v.get("new_session_with_revoked") is False
                                   and v.get("audit_session_close") is True),
    "opcua_lockout_other_client": lambda v: v.get("admin_success_pct") == 100.0,
    "opcua_idle_connections": lambda v: (v.get("idle_opened", 0) + v.get("idle_refused", 0)
                                         == 1000 and v.get("session_ok") is True),
    "concurrent_replays": lambda v: v.get("failed") == 0,
    "disk_full": lambda v: (not v.get("ran") or (
        v.get("answer") == 507 and v.get("state_after") in ("Ready", "SingleExecution")
        and v.get("job_after") == "Completed")),
}


def _ok(r: dict[str, Any]) -> bool:
    checks = {k: v for k, v in r.items() if isinstance(v, dict)}
    return (bool(checks) and all(p(checks[k]) for k, p in _PASS.items() if k in checks)
            and all((v.get("health_p99_ms") or 0) < 100 for v in checks.values()))


def hostile_table(r: dict[str, Any]) -> str:
    def g(k: str) -> dict[str, Any]:
        return r.get(k, {})

    rv, lo, mb = g("revocation_sse"), g("lockout_other_client"), g("modbus_fc6")
    ur, ul, ui = g("opcua_revocation"), g("opcua_lockout_other_client"), g("opcua_idle_connections")
    fl, rp, dk = g("scene_flood"), g("concurrent_replays"), g("disk_full")
    rows = [
        ("revocation_sse", "SSE events after revoke / reconnect",
         f"{rv.get('events_after_revoke')} / {rv.get('reconnect_status')}", "0 / 401"),
        ("lockout_other_client", "admin login success under another client's burst",
         f"{lo.get('admin_success_pct')} %", "100 %"),
        ("modbus_fc6", "Modbus FC 6 answers = effects", mb.get("fc6_answers_equal_effects"),
         "3/3"),
        ("opcua_revocation", "OPC UA calls after revoke / new session / audit close",
         f"{ur.get('calls_after_revoke')} of {ur.get('calls_tried')} / "
         f"{'accepted' if ur.get('new_session_with_revoked') else 'refused'} / "
         f"{ur.get('audit_session_close')}", "0 / refused / True"),
        ("opcua_lockout_other_client",
         "OPC UA admin login success under another client's wrong-password burst",
         f"{ul.get('admin_success_pct')} % of {ul.get('tries')}", "100 %"),
        ("opcua_idle_connections", "new OPC UA sessions at 1 000 idle connections",
         (f"{'ok' if ui.get('session_ok') else 'FAILED'} in {ui.get('session_s')} s "
          f"({ui.get('idle_opened')} opened, {ui.get('idle_closed_by_server')} closed by "
          "the server)"), "ok"),
        ("opcua_idle_connections", "/health p99 ms while the 1 000 are held",
         ui.get("health_p99_ms_held"), "< 100"),
        ("scene_flood", "scene-body flood answers", fl.get("answers"), "200 + 422"),
        ("concurrent_replays", "concurrent replays accepted / 429 / failed",
         f"{rp.get('accepted')} / {rp.get('refused_429')} / {rp.get('failed')}", "– / – / 0"),
        ("disk_full", "disk full: answer, condition, state → after",
         (f"{dk.get('answer')}, {dk.get('condition')!r}, {dk.get('state_when_full')} → "
          f"{dk.get('state_after')} in {dk.get('recovered_after_s')} s, next job "
          f"{dk.get('job_after')}") if dk.get("ran") else f"not run: {dk.get('why')}",
         "507, storage full, Error → Ready"),
    ]
    table = [(k, v, t) for key, k, v, t in rows if key in r]
    table += [(f"/health p99 ms during {k}", v.get("health_p99_ms"), "< 100")
              for k, v in r.items() if isinstance(v, dict)]
    w = max((len(k) for k, _, _ in table), default=5)
    lines = [f"| {'check'.ljust(w)} | value | target |", f"|{'-' * (w + 2)}|---|---|"]
    lines += [f"| {k.ljust(w)} | {v} | {t} |" for k, v, t in table]
    return "\n".join(lines)
