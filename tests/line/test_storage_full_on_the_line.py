"""Issue 27, finding 7: a full disk is seen on the line — the PLC's STATUS FAULT bit and
STATE register, OPC UA's StationState and ActiveConditions (the flat ``VisionSystem.Station``
view) — and clears by itself.

The full disk is SQLite's ``SQLITE_FULL`` (the database capped at its page count)."""

from __future__ import annotations

from station.line.plc import HR, Status
from tests.line.conftest import LINE_CFG, LINE_TOKEN, node, plc_client, ua_client, until

JOB = {"part_id": "p", "recipe_id": "fake"}


async def test_a_full_disk_is_a_fault_on_the_plc_and_opc_ua(mock_settings, line_station):
    settings = mock_settings(**LINE_CFG, store={"free_space_check_s": 3600})
    async with line_station(settings) as (rest, st, line, certs), plc_client(line) as plc, \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        st.store.free_space = lambda: 1.0
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        await st.store.run(lambda db: db.execute(
            f"PRAGMA max_page_count={db.execute('PRAGMA page_count').fetchone()[0]}"))
        for _ in range(200):  # until a write fails for space
            r = await rest.post("/api/v1/jobs", json=JOB)
            if r.status_code == 507 or st.storage.active:
                break
            await until(lambda: _idle(st), timeout_s=30)
        await until(lambda: _active(st), timeout_s=30)

        async def plc_sees(fault: bool) -> bool:
            regs = (await plc.read_holding_registers(HR.STATUS, count=2, device_id=1)).registers
            return bool(regs[0] & Status.FAULT) == fault and (regs[1] == 6) == fault

        async def ua_sees(fault: bool) -> bool:
            state = await node(ua_c, "VisionSystem.Station.StationState").read_value()
            conds = await node(ua_c, "VisionSystem.Station.ActiveConditions").read_value()
            has = any("storage_full: storage full: 1 MB free" in c for c in conds or [])
            return (state == "Error" and has) if fault else (state == "Ready" and not has)

        await until(lambda: plc_sees(True))
        await until(lambda: ua_sees(True))
        # Space is back: the line sees Ready again without a reset.
        st.store.free_space = lambda: 10_000.0
        await st.store.run(lambda db: db.execute("PRAGMA max_page_count=1073741823"))
        await st.storage.check()
        await until(lambda: plc_sees(False))
        await until(lambda: ua_sees(False))


async def _idle(st) -> bool:
    return not st.jobs.in_flight or st.storage.active


async def _active(st) -> bool:
    return st.storage.active
