"""PSD simulator: the register map as a plain pymodbus client sees it, load and faults."""

from __future__ import annotations

import numpy as np
import pytest
from pymodbus.client import AsyncModbusTcpClient

from drivers.psd.codec import DEVICE_ID, HR, IR, Status
from sim.devices.psd import PsdSimulator


def test_load_validates_and_adds_seeded_noise():
    s = PsdSimulator(seed=0, max_lines=10, max_points=10, noise_std=1e-3)
    with pytest.raises(ValueError, match=r"shape \(M, N, 2\)"):
        s.load(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="exceed"):
        s.load(np.zeros((11, 2, 2)))
    w = np.zeros((2, 3, 2), dtype=np.float32)
    s.load(w)
    again = PsdSimulator(seed=0, max_lines=10, max_points=10, noise_std=1e-3)
    again.load(w)
    np.testing.assert_array_equal(s.means, again.means)
    assert 0 < np.abs(s.means).max() < 1e-2
    with pytest.raises(ValueError, match="unknown PSD fault"):
        s.faults.add("fire")
    with pytest.raises(ValueError, match="max_points"):
        PsdSimulator(seed=0, max_points=20_000)


@pytest.mark.parametrize("server", ["fast", "pymodbus"])
async def test_register_map_seen_by_a_plain_pymodbus_client(server):
    async with PsdSimulator(seed=0, max_points=8, unit=3) as s:
        host, port = await s.serve_tcp(server=server)
        client = AsyncModbusTcpClient(host, port=port, timeout=1.0, retries=0, reconnect_delay=0)
        try:
            assert await client.connect()
            head = await client.read_input_registers(0, count=IR.HEADER_COUNT, device_id=3)
            assert head.registers == [DEVICE_ID, 3, 0, 0, 4096, 8, 0, 15]
            await client.write_registers(HR.LINES, [2, 3, 1], device_id=3)
            s.load(np.array([[[1.0, -2.5]] * 3, [[0.5, 0.25]] * 3], dtype=np.float32))
            head = await client.read_input_registers(0, count=IR.HEADER_COUNT, device_id=3)
            assert head.registers[IR.STATUS] == Status.ARMED | Status.COMPLETE
            assert head.registers[IR.LINES_DONE] == 2
            await client.write_register(HR.LINE_SELECT, 0, device_id=3)
            page = await client.read_input_registers(IR.PAGE_LINE, count=16 + 6, device_id=3)
            assert page.registers[:2] == [0, 3]
            # X block at 32, big word order: 1.0f = 3F80 0000, three points.
            assert page.registers[16:] == [0x3F80, 0, 0x3F80, 0, 0x3F80, 0]
            ys = await client.read_input_registers(IR.DATA + 2 * 8, count=6, device_id=3)
            assert ys.registers == [0xC020, 0, 0xC020, 0, 0xC020, 0]
            await client.write_register(HR.LINE_SELECT, 5, device_id=3)  # not acquired
            page = await client.read_input_registers(IR.PAGE_LINE, count=2, device_id=3)
            assert page.registers[0] == 0xFFFF
            bad = await client.write_register(HR.CONTROL, 7, device_id=3)
            assert bad.isError() and bad.exception_code == 3
            outside = await client.read_input_registers(IR.DATA + 4 * 8, count=2, device_id=3)
            assert outside.isError() and outside.exception_code == 2
            # Map version 3: FC 23 selects line 1 and reads its page, mirrored in the holding
            # registers at the input registers' addresses; the mirror is read-only.
            rw = await client.readwrite_registers(read_address=HR.PAGE, read_count=16 + 2,
                                                  write_address=HR.LINE_SELECT, values=[1],
                                                  device_id=3)
            assert rw.registers[:2] == [1, 3] and rw.registers[16:] == [0x3F00, 0]  # 0.5f
            assert (await client.read_holding_registers(HR.LINE_SELECT, count=1,
                                                        device_id=3)).registers == [1]
            mirror = await client.read_holding_registers(IR.DATA, count=2, device_id=3)
            assert mirror.registers == [0x3F00, 0]
            ro = await client.write_register(IR.DATA, 1, device_id=3)
            assert ro.isError() and ro.exception_code == 2
        finally:
            client.close()
