import asyncio

from drivers.errors import DeviceTimeoutError, StationError
from tests.conftest import cancel_leaked_tasks


def test_error_message_names_device_and_hint():
    err = DeviceTimeoutError("no LINE frame within 2.0 s", device="scanner", hint="check the cable")
    assert str(err) == "scanner: no LINE frame within 2.0 s — check the cable"
    assert isinstance(err, StationError)
    assert err.to_dict()["code"] == "timeout"


def test_leak_check_finds_and_cancels_leaked_task():
    async def body():
        before = set(asyncio.all_tasks())
        leaky = asyncio.create_task(asyncio.sleep(10), name="leaky")
        names = await cancel_leaked_tasks(before)
        return names, leaky

    names, leaky = asyncio.run(body())
    assert len(names) == 1 and names[0].startswith("leaky:")
    assert leaky.cancelled()


async def test_clean_async_test_passes():
    task = asyncio.create_task(asyncio.sleep(0))
    await task
