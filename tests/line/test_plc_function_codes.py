"""Every Modbus function code does exactly what it answers (issue 27, finding 4), and the
server bounds its connections. A real pymodbus client against the station's server.

Before the fix FC 6 (Write Single Register) answered exception 01 while the write took
effect — a PLC that retried a "failed" CONTROL write triggered twice.
"""

from __future__ import annotations

import asyncio
import logging

from pymodbus.client import AsyncModbusTcpClient

from station.line.plc import HR, Control, Status
from tests.line.conftest import LINE_CFG, plc_client, read_hr, until, wait_status

CFG = {**LINE_CFG, "opcua": {"enabled": False}}


async def _results(rest) -> int:
    return len((await rest.get("/api/v1/results")).json()["items"])


async def test_each_function_code_answers_what_it_does(mock_settings, line_station):
    async with line_station(mock_settings(**CFG)) as (rest, _station, line, _), \
            plc_client(line) as plc:
        assert (await rest.post("/api/v1/recipes/fake/prepare",
                                params={"wait": "true"})).status_code == 200
        await wait_status(plc, Status.READY, Status.READY)

        # FC 6 to a PLC register: success, and the value reads back.
        rr = await plc.write_register(HR.RECIPE_NO, 1, device_id=1)
        assert not rr.isError(), rr
        assert rr.registers == [1]
        assert await read_hr(plc, HR.RECIPE_NO, 1) == [1]
        # FC 6 to a station register: exception 02, and nothing changed.
        before = await read_hr(plc, HR.RESULT_SEQ, 1)
        rr = await plc.write_register(HR.RESULT_SEQ, 77, device_id=1)
        assert rr.isError() and rr.exception_code == 2
        assert await read_hr(plc, HR.RESULT_SEQ, 1) == before

        # FC 6 CONTROL edge: success, and exactly one job per rising edge.
        rr = await plc.write_register(HR.CONTROL, int(Control.TRIGGER), device_id=1)
        assert not rr.isError(), rr
        await wait_status(plc, Status.DONE, Status.DONE)
        assert not (await plc.write_register(HR.CONTROL, 0, device_id=1)).isError()
        await wait_status(plc, Status.DONE, 0)
        assert await _results(rest) == 1

        # FC 16 across the PLC/station boundary: exception 02, not even HR 8–9 written.
        await plc.write_registers(8, [0, 0], device_id=1)
        rr = await plc.write_registers(8, [5, 5, 5], device_id=1)
        assert rr.isError() and rr.exception_code == 2
        assert await read_hr(plc, 8, 2) == [0, 0]
        # FC 16 in range: success and effect.
        assert not (await plc.write_registers(8, [3, 4], device_id=1)).isError()
        assert await read_hr(plc, 8, 2) == [3, 4]

        # FC 23 (read/write): the write lands and the read part reads after it.
        rr = await plc.readwrite_registers(read_address=8, read_count=2, write_address=8,
                                           values=[6, 7], device_id=1)
        assert not rr.isError(), rr
        assert rr.registers == [6, 7]
        # FC 23 with an invalid read range: exception, and the write did not land.
        rr = await plc.readwrite_registers(read_address=30, read_count=5, write_address=8,
                                           values=[9, 9], device_id=1)
        assert rr.isError()
        assert await read_hr(plc, 8, 2) == [6, 7]
        # FC 23 writing a station register: exception 02, nothing written.
        rr = await plc.readwrite_registers(read_address=8, read_count=2, write_address=9,
                                           values=[1, 1], device_id=1)
        assert rr.isError() and rr.exception_code == 2
        assert await read_hr(plc, 8, 2) == [6, 7]
        # FC 23 CONTROL edge: one job.
        rr = await plc.readwrite_registers(read_address=HR.STATUS, read_count=1,
                                           write_address=HR.CONTROL,
                                           values=[int(Control.TRIGGER)], device_id=1)
        assert not rr.isError(), rr
        await wait_status(plc, Status.DONE, Status.DONE)
        await plc.write_register(HR.CONTROL, 0, device_id=1)
        await wait_status(plc, Status.DONE, 0)
        assert await _results(rest) == 2

        # Undocumented codes: exception 01 and no effect (FC 22 mask write, FC 4).
        rr = await plc.mask_write_register(address=8, and_mask=0, or_mask=0xFF, device_id=1)
        assert rr.isError() and rr.exception_code == 1
        assert await read_hr(plc, 8, 2) == [6, 7]
        assert (await plc.read_input_registers(0, count=1, device_id=1)).exception_code == 1


async def test_connection_limit_and_idle_timeout(mock_settings, line_station, caplog):
    cfg = {**CFG, "plc": {"modbus": {**CFG["plc"]["modbus"], "max_connections": 2,
                                     "idle_timeout_s": 0.5}}}
    caplog.set_level(logging.INFO, logger="station.line.plc")
    async with line_station(mock_settings(**cfg)) as (_rest, _station, line, _):
        clients = [AsyncModbusTcpClient("127.0.0.1", port=line.modbus.port, timeout=2,
                                        retries=0, reconnect_delay=0) for _ in range(3)]
        try:
            for c in clients[:2]:
                assert await c.connect()
                await read_hr(c, HR.STATUS, 1)
            await clients[2].connect()
            rr = None
            try:
                rr = await clients[2].read_holding_registers(HR.STATUS, count=1, device_id=1)
            except Exception:  # noqa: BLE001 (closed by the server: the client raises)
                rr = None
            assert rr is None or rr.isError(), "a third connection must be refused"
            await until(lambda: _true(line.modbus._server.refused >= 1), timeout_s=5)
            assert any("refused connection" in r.message for r in caplog.records)
            # The two silent ones are closed after idle_timeout_s; a new one then works.
            await until(lambda: _true(line.modbus._server.open_connections() == 0),
                        timeout_s=5)
            assert any("no request for" in r.message for r in caplog.records)
            fresh = AsyncModbusTcpClient("127.0.0.1", port=line.modbus.port, timeout=2,
                                         retries=0)
            assert await fresh.connect()
            assert len(await read_hr(fresh, HR.STATUS, 1)) == 1
            fresh.close()
        finally:
            for c in clients:
                c.close()


async def _true(value: bool) -> bool:
    await asyncio.sleep(0)
    return value
