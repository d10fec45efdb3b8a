"""SimCamera: T·p imaging, seeded noise with the right statistics, faults, real renders."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import sim
from drivers.camera import Camera
from drivers.errors import (
    ConnectionLostError,
    DeviceConfigError,
    DeviceTimeoutError,
    NotConnectedError,
)
from drivers.lfg import LfgClient
from sim.devices.camera import SimCamera
from sim.devices.lfg import LfgSimulator


def _transport(H: int, W: int, P: int, seed: int = 0) -> sp.csr_matrix:
    """Each camera pixel sees 1..3 emitter pixels with weights summing to <= 1."""
    rng = np.random.default_rng(seed)
    rows = np.repeat(np.arange(H * W), 3)
    cols = rng.integers(0, P, rows.size)
    vals = rng.uniform(0.0, 1 / 3, rows.size).astype(np.float32)
    return sp.csr_matrix((vals, (rows, cols)), shape=(H * W, P), dtype=np.float32)


async def _camera(T, shape, pattern=None, **kw) -> SimCamera:
    cam = SimCamera(lambda: (T, shape), pattern, **kw)
    await cam.connect()
    return cam


async def test_implements_the_camera_protocol_and_reports_info():
    T = _transport(6, 9, 20)
    cam = await _camera(T, (6, 9), lambda: np.ones(20))
    assert isinstance(cam, Camera)
    await cam.configure(exposure_us=1000.0)
    info = await cam.connect()
    assert (info.width, info.height, info.bit_depth) == (9, 6, 12)
    assert info.pixel_formats == ("Mono8", "Mono12") and info.trigger == "software"


async def test_noise_free_frame_is_t_times_p_scaled_by_exposure():
    T = _transport(8, 10, 30)
    p = np.random.default_rng(1).random(30).astype(np.float32)
    cam = await _camera(
        T, (8, 10), lambda: p, read_noise=0.0, full_well=4095.0, electrons_per_us=1.0
    )
    await cam.configure(exposure_us=2000.0)
    expect = 2000.0 * (T @ p).reshape(8, 10)
    assert np.allclose(cam.expected_electrons(), expect, rtol=1e-6)
    # g = 1 DN/e-; with Poisson noise the frames scatter around the expectation.
    frames = np.stack([await cam.snap(timeout_s=5.0) for _ in range(200)]).astype(float)
    assert frames.shape == (200, 8, 10)
    err = frames.mean(axis=0) - np.minimum(expect, 4095)
    assert np.all(np.abs(err) < 4 * np.sqrt(np.maximum(expect, 1) / 200) + 0.5)


async def test_noise_is_deterministic_with_the_seed():
    T = _transport(16, 16, 40)

    async def frames(seed):
        cam = await _camera(T, (16, 16), lambda: np.full(40, 0.5), seed=seed)
        await cam.configure(exposure_us=5000.0)
        return [await cam.snap(timeout_s=5.0) for _ in range(3)]

    a, b, c = await frames(0), await frames(0), await frames(1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], a[1])  # fresh noise per frame
    assert not np.array_equal(a[0], c[0])


async def test_mean_and_variance_follow_shot_plus_read_noise():
    H = W = 200
    T = sp.csr_matrix(np.full((H * W, 1), 0.4, dtype=np.float32))
    read = 12.0
    cam = await _camera(T, (H, W), None, read_noise=read, full_well=10000.0, seed=3)
    await cam.configure(exposure_us=5000.0)  # signal 0.4 * 5000 = 2000 e-
    g = cam.gain_dn_per_e
    img = (await cam.snap(timeout_s=10.0)).astype(np.float64)
    signal = 2000.0
    assert img.mean() == pytest.approx(g * signal, rel=0.002)
    # shot (Poisson: var = mean) + read noise, times g², plus ADC rounding 1/12
    assert img.var() == pytest.approx(g * g * (signal + read**2) + 1 / 12, rel=0.03)


async def test_full_well_saturates_and_mono8_keeps_the_top_bits():
    T = sp.csr_matrix(np.ones((4 * 4, 1), dtype=np.float32))
    cam = await _camera(T, (4, 4), None, full_well=1000.0, read_noise=0.0)
    await cam.configure(exposure_us=1e6)  # 1e6 e- into a 1000 e- well
    assert np.all(await cam.snap(timeout_s=5.0) == 4095)
    await cam.configure(exposure_us=1e6, pixel_format="Mono8")
    assert np.all(await cam.snap(timeout_s=5.0) == 255)
    assert (await cam.connect()).bit_depth == 8


async def test_configuration_and_pattern_errors():
    T = _transport(4, 4, 10)
    cam = SimCamera(lambda: (T, (4, 4)), lambda: np.ones(10))
    with pytest.raises(NotConnectedError):
        await cam.configure(exposure_us=100.0)
    await cam.connect()
    with pytest.raises(NotConnectedError, match="configure"):
        await cam.snap(timeout_s=1.0)
    with pytest.raises(DeviceConfigError, match=r"exposure 1\.0 us outside"):
        await cam.configure(exposure_us=1.0)
    with pytest.raises(DeviceConfigError, match="'Mono16' not available"):
        await cam.configure(exposure_us=100.0, pixel_format="Mono16")
    await cam.configure(exposure_us=100.0)
    wrong = SimCamera(lambda: (T, (4, 4)), lambda: np.ones(11))
    await wrong.connect()
    await wrong.configure(exposure_us=100.0)
    with pytest.raises(DeviceConfigError, match="11 pixels, the transport expects 10"):
        await wrong.snap(timeout_s=1.0)
    none = SimCamera(lambda: (T, (4, 4)))
    await none.connect()
    await none.configure(exposure_us=100.0)
    with pytest.raises(DeviceConfigError, match="no pattern source"):
        await none.snap(timeout_s=1.0)
    with pytest.raises(ValueError, match="sparse"):
        await SimCamera(lambda: (np.ones((16, 1)), (4, 4))).connect()
    with pytest.raises(ValueError, match="bit_depth"):
        SimCamera(lambda: (T, (4, 4)), bit_depth=20)


async def test_faults_timeout_and_disconnect():
    T = _transport(4, 4, 10)
    cam = await _camera(T, (4, 4), lambda: np.ones(10))
    await cam.configure(exposure_us=100.0)
    cam.faults.timeout_next()
    with pytest.raises(DeviceTimeoutError, match="trigger lost"):
        await cam.snap(timeout_s=0.05)
    assert (await cam.snap(timeout_s=1.0)).shape == (4, 4)
    cam.faults.disconnect()
    with pytest.raises(ConnectionLostError, match="reconnect"):
        await cam.snap(timeout_s=1.0)
    await cam.connect()
    assert (await cam.snap(timeout_s=1.0)).shape == (4, 4)
    await cam.stop(success=False)
    await cam.close()
    with pytest.raises(NotConnectedError):
        await cam.snap(timeout_s=1.0)


async def test_camera_sees_the_lfg_display_through_a_real_render():
    scene = sim.load_scene("config/scenes/lens-biconvex-bubble.yaml")
    render = sim.render_camera(scene, "lfg", shape=(16, 16), samples_per_pixel=2)
    V, U = render.emitter_shape
    async with LfgSimulator(display=(V, U), seed=0) as lfg:
        client = LfgClient("127.0.0.1", lfg.port, heartbeat_s=0)
        info = await client.connect(timeout_s=2.0)
        assert info.display == render.emitter_shape
        cam = SimCamera(lambda: render, lambda: lfg.display, seed=0, read_noise=0.0)
        await cam.connect()
        await cam.configure(exposure_us=20000.0)
        await client.clear()
        assert not (await cam.snap(timeout_s=10.0)).any()  # dark display, no read noise
        await client.fill(255)
        lit = await cam.snap(timeout_s=10.0)
        expect = render.image(lfg.display) * 20000.0 * cam.gain_dn_per_e
        assert lit.shape == render.image_shape and lit.any()
        assert np.all(lit[expect == 0] == 0)  # no light, no shot noise
        g = cam.gain_dn_per_e
        sigma_dn = g * np.sqrt(expect / g)  # shot noise in DN
        assert np.all(np.abs(lit - np.minimum(expect, 4095)) <= 5 * sigma_dn + 1)
        await client.close()
