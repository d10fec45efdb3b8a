"""Scanner simulator: the noise model, the fault hook, and a scan of a real render."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import sim
from drivers.psd import PsdDevice
from drivers.scanner import ScanConfig, ScannerDevice, codec
from sim.devices.psd import PsdSimulator
from sim.devices.scanner import ScannerSimulator, acquire_counts


def flat_map(value: float, shape=(40, 50, 3, 3)) -> np.ndarray:
    return np.full(shape, value, dtype=np.float32)


def test_counts_are_seeded_and_fresh_per_generator():
    a = flat_map(0.3)
    one = acquire_counts(a, np.random.default_rng(1))
    again = acquire_counts(a, np.random.default_rng(1))
    other = acquire_counts(a, np.random.default_rng(2))
    np.testing.assert_array_equal(one, again)
    assert not np.array_equal(one, other)
    assert one.dtype == np.uint16 and one.shape == a.shape


def test_noise_statistics_match_the_model():
    a = flat_map(0.5)
    counts = acquire_counts(
        a, np.random.default_rng(0), full_well_e=20_000, read_noise_counts=1.5, laser_drift=0.0
    ).astype(np.float64)
    scale = 4095 / 20_000
    assert counts.mean() == pytest.approx(0.5 * 4095, rel=2e-3)
    # Shot noise of 10 000 e- scaled to counts, plus read noise, plus quantisation.
    expected_std = np.sqrt(10_000 * scale**2 + 1.5**2 + 1 / 12)
    assert counts.std() == pytest.approx(expected_std, rel=0.05)


def test_laser_drift_modulates_lines_and_adc_clips():
    a = flat_map(0.5, shape=(64, 200, 1, 1))
    counts = acquire_counts(a, np.random.default_rng(0), laser_drift=0.05, read_noise_counts=0)
    per_line = counts.mean(axis=(1, 2, 3)) / (0.5 * 4095)
    assert per_line.max() == pytest.approx(1.05, abs=0.01)
    assert per_line.min() == pytest.approx(0.95, abs=0.01)
    sat = acquire_counts(flat_map(1.0), np.random.default_rng(0), exposure_us=30.0, bit_depth=8)
    assert sat.max() == 255 and (sat == 255).mean() > 0.99
    dark = acquire_counts(flat_map(0.0), np.random.default_rng(0), read_noise_counts=3.0)
    assert dark.min() == 0 and dark.mean() < 3.0


def _plain_counts(a, rng, *, bit_depth=12, exposure_us=10.0, reference_exposure_us=10.0,
                 full_well_e=20_000.0, read_noise_counts=1.5, laser_drift=0.01):
    """The noise model as one plain expression (the implementation works in place)."""
    a = np.asarray(a, dtype=np.float64)
    full_scale = (1 << bit_depth) - 1
    phase = rng.uniform(0.0, 2.0 * np.pi)
    gain = 1.0 + laser_drift * np.sin(2.0 * np.pi * np.arange(a.shape[0]) / a.shape[0] + phase)
    mean = np.clip(a, 0.0, None) * gain[:, None, None, None] * (
        full_well_e * exposure_us / reference_exposure_us)
    counts = rng.poisson(mean) * (full_scale / full_well_e)
    counts += rng.normal(0.0, read_noise_counts, size=counts.shape)
    return np.clip(np.rint(counts), 0, full_scale).astype(np.uint16)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("kw", [{}, {"bit_depth": 8, "exposure_us": 30.0},
                                {"read_noise_counts": 0.0, "laser_drift": 0.05}])
def test_acquire_counts_is_bit_for_bit_the_plain_noise_model(dtype, kw):
    a = np.random.default_rng(5).random((6, 9, 3, 3)).astype(dtype)
    a[0, 0, 0, 0], a[1, 1] = -0.1, 1.5  # below zero (clipped) and saturating
    kept = a.copy()
    got = acquire_counts(a, np.random.default_rng([3, 1]), **kw)
    np.testing.assert_array_equal(got, _plain_counts(a, np.random.default_rng([3, 1]), **kw))
    np.testing.assert_array_equal(a, kept)  # the input map is not written to


@pytest.mark.parametrize("step", [1, 4, 100])
def test_noise_drawn_in_steps_of_lines_is_bit_for_bit_and_can_be_cancelled(monkeypatch, step):
    """The draw ahead goes in steps of lines so it can stop: the same numbers as one draw."""
    from sim.devices import scanner as sc

    a = np.random.default_rng(6).random((11, 5, 3, 3)).astype(np.float32)
    monkeypatch.setattr(sc, "_DRAW_STEP_LINES", step)
    kw = sc._noise_kw({"exposure_us": 20.0})
    got = sc._acquire_counts(a, np.random.default_rng([4, 2]), lambda: False, **kw)
    np.testing.assert_array_equal(
        got, acquire_counts(a, np.random.default_rng([4, 2]), exposure_us=20.0))
    calls = []
    assert sc._acquire_counts(a, np.random.default_rng(0),
                              lambda: calls.append(1) or len(calls) > 1, **kw) is None


async def test_a_scan_without_counts_stops_the_noise_drawn_ahead_for_its_index():
    """A PSD scan (no counts) after a CMD scan takes the index the next noise was drawn
    for: that draw is stopped, not left to compete with the PSD scan; counts stay exact."""
    shape = (6, 8, 3, 3)
    m = np.random.default_rng(2).random(shape).astype(np.float32)
    s = ScannerSimulator(lambda lines, points: SimpleNamespace(deflection_map=m), seed=9)
    dev = ScannerDevice.from_url(await s.serve_tcp())
    try:
        await dev.connect(2.0)
        await dev.configure(ScanConfig(6, 8))
        first = await dev.scan(timeout_s=10.0)
        ahead = s._ahead
        assert ahead is not None and ahead.index == 1
        await dev.configure(ScanConfig(6, 8, counts=False))
        await dev.scan_lines(timeout_s=10.0)
        assert s._ahead is None and ahead._cancel.is_set()
        ahead.thread.join(10.0)
        await dev.configure(ScanConfig(6, 8))
        third = await dev.scan(timeout_s=10.0)
    finally:
        await dev.close()
        await s.close()
    np.testing.assert_array_equal(first, s.expected_counts(6, 8, scan_index=0))
    np.testing.assert_array_equal(third, s.expected_counts(6, 8, scan_index=2))
    assert (s.draws_at_start, s.draws_ahead_used) == (2, 0)


async def test_draw_ahead_gives_the_same_counts_and_follows_changes():
    """Scan i+1's noise is drawn during scan i; what a scan sends does not change, and a
    draw made for other settings (here the exposure) is not used."""
    shape = (6, 8, 3, 3)
    m = np.random.default_rng(2).random(shape).astype(np.float32)
    s = ScannerSimulator(lambda lines, points: SimpleNamespace(deflection_map=m), seed=9)
    plain = ScannerSimulator(lambda lines, points: SimpleNamespace(deflection_map=m), seed=9,
                             draw_ahead=False)
    dev = ScannerDevice.from_url(await s.serve_tcp())
    try:
        await dev.connect(2.0)
        await dev.configure(ScanConfig(6, 8))
        got = [await dev.scan(timeout_s=10.0) for _ in range(3)]
        await dev.configure(ScanConfig(6, 8, exposure_us=20.0))
        got.append(await dev.scan(timeout_s=10.0))
    finally:
        await dev.close()
        await s.close()
    assert (s.draws_at_start, s.draws_ahead_used) == (2, 2)  # first scan, new exposure
    for i, counts in enumerate(got):
        exposure = 20.0 if i == 3 else 10.0
        np.testing.assert_array_equal(
            counts, plain.expected_counts(6, 8, scan_index=i, exposure_us=exposure))


def test_acquire_counts_validates():
    with pytest.raises(ValueError, match=r"shape \(M, N, J, K\)"):
        acquire_counts(np.zeros((3, 3)), np.random.default_rng(0))
    with pytest.raises(ValueError, match="bit_depth"):
        acquire_counts(flat_map(0.1), np.random.default_rng(0), bit_depth=20)


def test_fault_hook_validates_and_fires_once():
    s = ScannerSimulator(lambda m, n: SimpleNamespace(deflection_map=flat_map(0.1, (m, n, 3, 3))),
                         seed=0)
    with pytest.raises(ValueError, match="unknown scanner fault 'melt'"):
        s.faults.add("melt", line=0)
    with pytest.raises(ValueError, match="seconds > 0"):
        s.faults.add("stall", line=0)
    s.faults.add("drop", line=2)
    assert s.faults.take(1) == [] and [f.kind for f in s.faults.take(2)] == ["drop"]
    assert s.faults.take(2) == [] and s.faults.pending == []
    chosen = s.faults.add_random("duplicate", rate=0.5, lines=100, rng=np.random.default_rng(0))
    assert 30 < len(chosen) < 70 and len(s.faults.pending) == len(chosen)
    s.faults.clear()
    assert s.faults.pending == []


async def test_provider_shape_mismatch_is_an_internal_error_frame():
    bad = ScannerSimulator(lambda m, n: SimpleNamespace(deflection_map=flat_map(0.1, (2, 2, 3, 3))),
                           seed=0)
    dev = ScannerDevice.from_url(await bad.serve_tcp())
    try:
        await dev.connect(2.0)
        await dev.configure(ScanConfig(4, 5))
        with pytest.raises(Exception, match="INTERNAL") as err:
            await dev.scan(timeout_s=2.0)
        assert err.value.device == "scanner"
    finally:
        await dev.close()
        await bad.close()


async def test_real_render_scanned_through_the_driver_with_psd_hook():
    """A tiny real render of the reference lens goes through both wires bit for bit."""
    scene = sim.load_scene("config/scenes/lens-biconvex-ok.yaml")

    def provider(lines: int, points: int):
        return sim.render_scanner(scene, spatial=(lines, points), angular=(3, 3),
                                  rays_per_beam=16)

    seen = []
    s = ScannerSimulator(provider, seed=3, angular=(3, 3))
    psd_sim = PsdSimulator(seed=3)
    s.on_scan_start(lambda render, config: seen.append((render.psd.shape, config)))
    s.on_scan_start(lambda render, config: psd_sim.load(render.psd))
    dev = ScannerDevice.from_url(await s.serve_tcp())
    psd = PsdDevice.tcp(*await psd_sim.serve_tcp())
    try:
        await dev.connect(2.0)
        await psd.connect()
        await dev.configure(ScanConfig(5, 7, psd=True))
        await psd.arm(5, 7)
        a = await dev.scan(timeout_s=10.0)
        w = await psd.read_means(5, 7, timeout_s=5.0)
    finally:
        await dev.close()
        await psd.close()
        await s.close()
        await psd_sim.close()
    render = provider(5, 7)
    np.testing.assert_array_equal(w, render.psd)  # the same part, through Modbus
    expected = acquire_counts(render.deflection_map, np.random.default_rng([3, 0]))
    np.testing.assert_array_equal(a, expected)
    np.testing.assert_array_equal(a, s.scans[0].counts)
    assert seen == [((5, 7, 2), codec.Configure(5, 7, 10.0, True))]
    # Counts follow the render: the brightest bin per point is the render's brightest bin.
    bright = a.reshape(5, 7, 9).argmax(axis=2)
    want = render.deflection_map.reshape(5, 7, 9).argmax(axis=2)
    lit = render.deflection_map.reshape(5, 7, 9).max(axis=2) > 0.2
    assert lit.any() and np.array_equal(bright[lit], want[lit])


async def test_set_optics_changes_info_on_next_connect():
    s = ScannerSimulator(lambda m, n: SimpleNamespace(deflection_map=flat_map(0.1, (m, n, 5, 7))),
                         seed=0)
    with pytest.raises(ValueError, match="max_angle_deg"):
        s.set_optics(angular=(5, 7), max_angle_deg=95.0)
    s.set_optics(angular=(5, 7), max_angle_deg=4.0)
    dev = ScannerDevice.from_url(await s.serve_tcp())
    try:
        info = await dev.connect(2.0)
        await dev.configure(ScanConfig(2, 3))
        a = await dev.scan(timeout_s=5.0)
    finally:
        await dev.close()
        await s.close()
    assert info.angular == (5, 7) and info.max_angle_deg == 4.0 and a.shape == (2, 3, 5, 7)


async def test_simulator_answers_bad_host_frames_with_bad_frame_errors():
    s = ScannerSimulator(lambda m, n: SimpleNamespace(deflection_map=flat_map(0.1, (m, n, 3, 3))),
                         seed=0)
    session = s._session_factory("test")
    bad = bytearray(codec.encode(codec.Configure(2, 2, 10.0, False), 1))
    bad[-1] ^= 0xFF
    session.receive(bytes(bad) * 500 + codec.encode(codec.GetInfo(), 2))
    replies = codec.FrameDecoder().feed(b"".join(session.outbox))
    kinds = [type(f.message).__name__ for f in replies]
    assert kinds == ["Error"] * 500 + ["Info"]
    assert replies[0].message.code == codec.ErrorCode.BAD_FRAME
    assert s.config is None  # nothing of the damaged CONFIGURE was applied


async def test_simulator_memory_stays_flat_over_many_scans():
    """Each scan's counts are one acquisition (here 48×48×3×3 uint16 = 41 kB); a simulator
    that kept every scan grew by that much per job (issue 14: ≈1.45 MB per daemon job)."""
    import gc
    import tracemalloc

    shape = (48, 48, 3, 3)
    m = flat_map(0.3, shape)
    s = ScannerSimulator(lambda lines, points: SimpleNamespace(deflection_map=m), seed=5)
    dev = ScannerDevice.from_url(await s.serve_tcp())
    per_scan = int(np.prod(shape)) * 2
    try:
        await dev.connect(2.0)
        await dev.configure(ScanConfig(shape[0], shape[1]))
        tracemalloc.start()
        for _ in range(6):  # warm-up: fills the bounded history
            await dev.scan(timeout_s=10.0)
        gc.collect()
        # Only what the simulator and the driver allocate: in the whole suite other
        # tests' leftover threads allocate too, and tracemalloc counts every thread.
        own = [tracemalloc.Filter(True, "*/sim/*"), tracemalloc.Filter(True, "*/drivers/*")]
        before = tracemalloc.take_snapshot().filter_traces(own)
        for _ in range(30):
            last = await dev.scan(timeout_s=10.0)
        gc.collect()
        after = tracemalloc.take_snapshot().filter_traces(own)
        grown = sum(st.size_diff for st in after.compare_to(before, "filename"))
        tracemalloc.stop()
    finally:
        await dev.close()
        await s.close()
    assert s.scan_count == 36 and len(s.scans) <= 4
    # The latest scan is still there for tests, and its noise seed follows the scan count.
    np.testing.assert_array_equal(last, s.scans[-1].counts)
    np.testing.assert_array_equal(last, s.expected_counts(shape[0], shape[1], scan_index=35))
    assert grown < 5 * per_scan, f"grew {grown} B over 30 scans ({per_scan} B per scan)"
