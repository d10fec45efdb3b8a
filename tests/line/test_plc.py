"""The Modbus TCP PLC handshake with a real pymodbus client (a PLC's task, in Python).

Mock tier for the handshake itself (instant fake method: 100 cycles in a few
seconds); one sim-tier test drives real PSD inspections of OK and NOK lenses.
"""

from __future__ import annotations

import asyncio

import pytest
from asyncua import ua
from asyncua.ua.uaerrors import UaStatusCodeError

from station.line.plc import HR, Control, ErrorCode, ResultCode, Status
from station.line.plc.modbus import NO_INT16, NO_UINT16, Optics, figure_registers
from tests.line.conftest import (
    LINE_CFG,
    LINE_TOKEN,
    Events,
    call,
    node,
    plc_client,
    read_hr,
    result_content,
    subscribe_results,
    ua_client,
    until,
    wait_status,
    write_hr,
)

DONE, OK, NOK, ERR = Status.DONE, Status.OK, Status.NOK, Status.ERROR
SM = "VisionSystem.VisionStateMachine."
CAUSE = ua.Variant(0, ua.VariantType.Int32)
NONE = ua.Variant(None, ua.VariantType.Null)
NO_PARAMETERS = ua.Variant([], ua.VariantType.ExtensionObject)


def reg(block: list[int], address: int) -> int:
    """A register from a ``wait_status`` block (which starts at HR 10)."""
    return block[address - HR.STATUS]


async def cycle(plc, part_no: int, recipe_no: int = 0, timeout_s: float = 10.0) -> list[int]:
    """One 4-phase handshake: data, TRIGGER↑, wait DONE, TRIGGER↓, wait DONE↓."""
    await write_hr(plc, HR.RECIPE_NO, [recipe_no, part_no >> 16, part_no & 0xFFFF])
    await write_hr(plc, HR.CONTROL, [Control.TRIGGER])
    block = await wait_status(plc, DONE, DONE, timeout_s)
    assert block[0] & Status.TRIGGER_ACK and not block[0] & Status.BUSY
    await write_hr(plc, HR.CONTROL, [0])
    after = await wait_status(plc, DONE | Status.TRIGGER_ACK, 0)
    assert not after[0] & (OK | NOK | ERR), "the done group clears with the trigger"
    assert reg(after, HR.RESULT_SEQ) == reg(block, HR.RESULT_SEQ), "results stay readable"
    return block


async def test_hundred_cycles_ok_nok_and_sequence(mock_settings, line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _station, line, _), \
            plc_client(line) as plc:
        assert (await rest.post("/api/v1/recipes/fake/prepare",
                                params={"wait": "true"})).status_code == 200
        first = await wait_status(plc, Status.READY, Status.READY)
        assert reg(first, HR.RESULT_SEQ) == 0 and reg(first, HR.STATE) == 2  # Ready
        expected = []
        for i in range(1, 101):
            nok = i % 3 == 0
            rest.scanner.defect_at = (4, 4) if nok else None
            block = await cycle(plc, 70_000 + i, recipe_no=1 if i == 1 else 0)
            assert block[0] & (OK | NOK | ERR) == (NOK if nok else OK), i
            assert reg(block, HR.RESULT_SEQ) == i
            assert reg(block, HR.RESULT_CODE) == (ResultCode.NOK if nok else ResultCode.OK)
            assert reg(block, HR.DEFECT_COUNT) == (1 if nok else 0)
            assert reg(block, HR.ERROR_CODE) == ErrorCode.NONE
            part = (reg(block, HR.RESULT_PART_ID_HI) << 16) | reg(block, HR.RESULT_PART_ID_LO)
            assert part == 70_000 + i
            assert reg(block, HR.ACTIVE_RECIPE_NO) == 1
            # HR 22–30: no lens recipe; the fake method's 2×2 blob has no beams → unknown
            figs = await read_hr(plc, HR.OPTICS, 9)
            assert figs[0] == Optics.NOT_MEASURED and figs[1:4] == [NO_INT16, NO_INT16,
                                                                    NO_UINT16]
            assert figs[4:] == [0, 0, 0, 0, 1 if nok else 0], (i, figs)
            expected.append(("NOK" if nok else "OK", str(70_000 + i)))
        # REST saw the same 100 jobs, verdicts and part ids.
        items = (await rest.get("/api/v1/results", params={"limit": 200})).json()["items"]
        got = sorted((r["content"]["verdict"], r["part_id"]) for r in items)
        assert got == sorted(expected)
        assert len(line.modbus.latencies) == 100
        # Heartbeat moves (every 0.05 s here).
        hb = (await read_hr(plc, HR.HEARTBEAT, 1))[0]

        async def beat():
            return (await read_hr(plc, HR.HEARTBEAT, 1))[0] != hb

        await until(beat, 5)


async def test_fault_shows_on_all_three_and_plc_reset(mock_settings, line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, station, line, certs), \
            plc_client(line) as plc, \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        conditions = Events()
        await subscribe_results(ua_c, conditions, "StationConditionEventType")
        rest.scanner.fault = "laser power dropped"
        rest.scanner.broken = True  # the fault stays until someone fixes it
        block = await cycle(plc, 5, recipe_no=1)
        assert block[0] & (OK | NOK | ERR) == ERR
        assert reg(block, HR.RESULT_CODE) == ResultCode.FAILED
        assert reg(block, HR.ERROR_CODE) == ErrorCode.JOB_FAILED
        # The fault on all three: Modbus, REST, OPC UA (variables and a condition event).
        block = await wait_status(plc, Status.FAULT, Status.FAULT)
        assert reg(block, HR.STATE) == 6 and reg(block, HR.CONDITION_COUNT) == 1
        assert not block[0] & Status.READY
        system = (await rest.get("/api/v1/system")).json()
        assert system["state"] == "Error" and system["conditions"][0]["code"] == "laser_fault"
        ev = await conditions.next()
        assert (ev.Code, ev.Device) == ("laser_fault", "scanner")

        async def ua_error():
            return (await node(ua_c, SM + "CurrentState").read_value()).Text == "Error"

        await until(ua_error)
        active = await node(ua_c, "VisionSystem.Station.ActiveConditions").read_value()
        text = station.sm.conditions[0].text
        assert "laser power dropped" in text and active == [f"scanner/laser_fault: {text}"]
        # A trigger while faulted is answered (DONE + ERROR, NOT_READY), never left hanging.
        block = await cycle(plc, 6)
        assert block[0] & ERR and reg(block, HR.ERROR_CODE) == ErrorCode.NOT_READY
        # PLC reset while the device still fails: RESET_FAILED, still Error.
        await write_hr(plc, HR.CONTROL, [Control.RESET])

        async def reset_failed():
            return (await read_hr(plc, HR.ERROR_CODE, 1))[0] == ErrorCode.RESET_FAILED

        await until(reset_failed)
        await write_hr(plc, HR.CONTROL, [0])
        assert station.sm.state.value == "Error"
        # Fixed: the next RESET edge brings the station back for everyone.
        rest.scanner.broken = False
        await write_hr(plc, HR.CONTROL, [Control.RESET])
        block = await wait_status(plc, Status.READY | Status.FAULT, Status.READY)
        assert reg(block, HR.ERROR_CODE) == ErrorCode.NONE and reg(block, HR.STATE) == 2
        await write_hr(plc, HR.CONTROL, [0])
        assert (await rest.get("/api/v1/system")).json()["state"] == "Ready"

        async def ua_ready():
            return await node(ua_c, "VisionSystem.Station.StationState").read_value() == "Ready"

        await until(ua_ready)
        block = await cycle(plc, 7)
        assert block[0] & OK


@pytest.mark.parametrize("via", ["rest", "opcua", "plc"])
async def test_halt_from_any_interface_halts_for_all(mock_settings, line_station, via):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _station, line, certs), \
            plc_client(line) as plc, \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        await call(ua_c, "VisionSystem.Station.SelectRecipe", "fake")
        if via == "rest":
            assert (await rest.post("/api/v1/system/halt")).status_code == 200
        elif via == "opcua":
            await call(ua_c, SM + "Halt", CAUSE, "")
        else:
            await write_hr(plc, HR.CONTROL, [Control.HALT])
        block = await wait_status(plc, Status.HALTED, Status.HALTED)
        assert reg(block, HR.STATE) == 5 and not block[0] & Status.READY
        assert (await rest.get("/api/v1/system")).json()["state"] == "Halted"

        async def ua_halted():
            return (await node(ua_c, SM + "CurrentState").read_value()).Text == "Halted"

        await until(ua_halted)
        assert rest.scanner.stops and rest.scanner.stops[-1] is False  # devices made safe
        # Nothing starts anywhere while halted.
        r = await rest.post("/api/v1/jobs", json={"part_id": "x", "recipe_id": "fake"})
        assert r.status_code == 409
        with pytest.raises(UaStatusCodeError) as err:
            await call(ua_c, SM + "AutomaticModeStateMachine.StartSingleJob", "", "y", "",
                       NONE, NO_PARAMETERS)
        assert err.value.code == ua.StatusCodes.BadInvalidState
        await write_hr(plc, HR.CONTROL, [0])
        block = await cycle(plc, 9)
        assert block[0] & ERR and reg(block, HR.ERROR_CODE) == ErrorCode.NOT_READY
        # Reset (from OPC UA here) brings every interface back.
        await call(ua_c, SM + "Reset", CAUSE, "")
        await wait_status(plc, Status.READY | Status.HALTED, Status.READY)
        assert (await cycle(plc, 10))[0] & OK


async def test_bad_input_overrun_and_pulse_trigger(mock_settings, line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _station, line, _), \
            plc_client(line) as plc:
        # Station-owned registers are read-only; input registers are not served.
        for address, values in ((HR.STATUS, [1]), (8, [0, 0, 0])):
            rr = await plc.write_registers(address, values, device_id=1)
            assert rr.isError(), address
        assert (await plc.read_input_registers(0, count=1, device_id=1)).isError()
        assert (await plc.read_holding_registers(30, count=3, device_id=1)).isError()
        # No recipe selected and none given; then an unknown recipe number.
        block = await cycle(plc, 1, recipe_no=0)
        assert block[0] & ERR and reg(block, HR.ERROR_CODE) == ErrorCode.NO_RECIPE
        assert reg(block, HR.RESULT_CODE) == ResultCode.REJECTED
        block = await cycle(plc, 2, recipe_no=9)
        assert reg(block, HR.ERROR_CODE) == ErrorCode.UNKNOWN_RECIPE
        # Known but not prepared (state Initialized: the station cannot run jobs).
        block = await cycle(plc, 3, recipe_no=1)
        assert reg(block, HR.ERROR_CODE) == ErrorCode.NOT_READY
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})

        # A second trigger while busy is flagged and ignored: one job, one result.
        rest.scanner.gate = asyncio.Event()
        await write_hr(plc, HR.CONTROL, [Control.TRIGGER])
        await wait_status(plc, Status.BUSY, Status.BUSY)
        await write_hr(plc, HR.CONTROL, [0])
        await write_hr(plc, HR.CONTROL, [Control.TRIGGER])
        block = await wait_status(plc, Status.TRIGGER_OVERRUN, Status.TRIGGER_OVERRUN)
        assert block[0] & Status.BUSY
        # Pulse mode: the trigger drops before DONE; DONE then stays until the next edge.
        await write_hr(plc, HR.CONTROL, [0])
        rest.scanner.gate.set()
        block = await wait_status(plc, DONE, DONE)
        await asyncio.sleep(0.1)
        again = await read_hr(plc, HR.STATUS, 1)
        assert again[0] & (DONE | OK) == DONE | OK
        assert reg(block, HR.RESULT_SEQ) == 4
        items = (await rest.get("/api/v1/results")).json()["items"]
        assert len(items) == 1
        block = await cycle(plc, 5)
        assert not block[0] & Status.TRIGGER_OVERRUN and reg(block, HR.RESULT_SEQ) == 5


def test_figure_registers_scale_sign_and_saturate():
    content = {"defects": [{"class": "bubble"}, {"class": "scratch"}, {"class": "bubble"},
                           {"class": "shape"}, {}],
               "optics": {"focal_mm": 32.1, "power_dpt": 31.152, "power_error_pct": -1.337,
                          "decenter_mm": [0.03, -0.04], "ok": False}}
    regs = figure_registers(content)
    assert regs[HR.OPTICS] == Optics.OUT_OF_TOLERANCE
    assert regs[HR.POWER_CDPT] == 3115
    assert regs[HR.POWER_ERROR_BP] == (-134) & 0xFFFF  # two's complement int16
    assert regs[HR.DECENTER_UM] == 50
    assert [regs[a] for a in range(HR.BUBBLE_COUNT, HR.UNKNOWN_COUNT + 1)] == [2, 0, 1, 1, 1]
    content["optics"].update(ok=True, power_dpt=-400.0, decenter_mm=[80.0, 0.0])
    regs = figure_registers(content)
    assert regs[HR.OPTICS] == Optics.IN_TOLERANCE
    assert regs[HR.POWER_CDPT] == (-0x7FFF) & 0xFFFF and regs[HR.DECENTER_UM] == 65534
    none = figure_registers(None)
    assert none[HR.OPTICS] == Optics.NOT_MEASURED and none[HR.POWER_CDPT] == NO_INT16
    assert none[HR.DECENTER_UM] == NO_UINT16 and none[HR.UNKNOWN_COUNT] == 0
    assert max(none) < HR.COUNT and HR.CYCLE_MS == 21  # appended: old addresses unchanged


def test_settings_bounds(mock_settings):
    with pytest.raises(ValueError, match=r"plc\.modbus\.unit"):
        mock_settings(plc={"modbus": {"unit": 300}})
    with pytest.raises(ValueError, match=r"plc\.modbus\.port"):
        mock_settings(plc={"modbus": {"port": 70000}})
    with pytest.raises(ValueError, match="RECIPE_NO is a register"):
        mock_settings(plc={"modbus": {"recipe_numbers": {0: "fake"}}})


@pytest.mark.slow
async def test_sim_ok_and_nok_lenses_through_plc_and_opcua(sim_settings, line_station):
    """Real PSD inspections (48×48 lens renders) triggered by the PLC, seen on OPC UA."""
    import yaml

    from tests.station.conftest import BUBBLE, sim_recipe

    cfg = {**LINE_CFG, "plc": {"modbus": {"enabled": True, "port": 0,
                                          "recipe_numbers": {7: "psd-small",
                                                             8: "psd-optics"}}}}
    settings = sim_settings(**cfg)
    # The PSD recipe measuring the lens (issue 24): figures on the PLC and OPC UA.
    (settings.recipes_dir / "psd-optics.yaml").write_text(yaml.safe_dump(
        {**sim_recipe("psd-optics", "psd", 0.02), "optics": {"enabled": True}}))
    async with line_station(settings) as (rest, _station, line, certs), \
            plc_client(line) as plc, \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        r = await rest.post("/api/v1/recipes/psd-small/prepare", params={"wait": "true"})
        assert r.status_code == 200, r.text
        events = Events()
        await subscribe_results(ua_c, events)
        for k, (scene, verdict) in enumerate(((("lens-small-ok#7"), OK), (BUBBLE, NOK),
                                              ("lens-small-ok#8", OK)), start=1):
            assert (await rest.put("/api/v1/sim/part", json={"scene": scene})).status_code == 200
            block = await cycle(plc, 100 + k, recipe_no=7, timeout_s=120)  # cold renders
            assert block[0] & (OK | NOK | ERR) == verdict, (k, block)
            assert (reg(block, HR.DEFECT_COUNT) > 0) == (verdict == NOK)
            ev = await events.next(10)
            pairs = result_content(ev)
            assert ev.PartId.Id == str(100 + k)
            assert pairs["Verdict"] == ("OK" if verdict == OK else "NOK")
            assert pairs["DefectCount"] == reg(block, HR.DEFECT_COUNT)
        # A lens recipe: the optics figures and the classes, the same on all three.
        r = await rest.post("/api/v1/recipes/psd-optics/prepare", params={"wait": "true"})
        assert r.status_code == 200, r.text
        for k, scene in enumerate(("lens-small-ok#7", BUBBLE), start=10):
            assert (await rest.put("/api/v1/sim/part", json={"scene": scene})).status_code == 200
            block = await cycle(plc, 100 + k, recipe_no=8, timeout_s=120)
            ev = await events.next(10)
            content = (await rest.get(f"/api/v1/results/{ev.JobId.Id}")).json()["content"]
            o = content["optics"]
            figs = await read_hr(plc, HR.OPTICS, 9)
            assert figs[0] == Optics.IN_TOLERANCE and o["ok"] is True, o
            assert figs[1] == round(o["power_dpt"] * 100) and 3000 < figs[1] < 12000
            assert figs[3] == round(1000 * (o["decenter_mm"][0] ** 2
                                            + o["decenter_mm"][1] ** 2) ** 0.5)
            classes = [d["class"] for d in content["defects"]]
            assert sum(figs[4:]) == len(classes) == reg(block, HR.DEFECT_COUNT)
            assert figs[4:] == [classes.count(c) for c in ("bubble", "inclusion", "scratch",
                                                           "shape", "unknown")]
            last = "VisionSystem.Station.LastResult."
            assert await node(ua_c, last + "FocalLength_mm").read_value() == o["focal_mm"]
            assert await node(ua_c, last + "Power_dpt").read_value() == o["power_dpt"]
            assert await node(ua_c, last + "OpticsMeasured").read_value() is True
            assert await node(ua_c, last + "DefectClasses").read_value() == classes
            assert await node(ua_c, last + "BubbleCount").read_value() == figs[4]
            assert (await node(ua_c, last + "DecenterX_mm").read_value()
                    == o["decenter_mm"][0])
        assert classes, "the bubble lens has defects"


async def test_busy_ends_even_if_the_result_event_was_lost(mock_settings, line_station):
    """The bus's bounded subscriber queue may drop events; BUSY must not hang forever."""
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _station, line, _), \
            plc_client(line) as plc:
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        line.modbus.on_event_orig = line.modbus.on_event
        dropped = []

        async def lose_result(event, result):
            if event.type == "ResultReady" and event.id:
                dropped.append(event.data["job_id"])  # as if the queue had overflowed
                return None
            return await line.modbus.on_event_orig(event, result)

        line.modbus.on_event = lose_result
        block = await cycle(plc, 1, recipe_no=1)
        assert dropped and block[0] & OK and reg(block, HR.RESULT_SEQ) == 1
