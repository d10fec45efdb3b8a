"""Acquisitions for the evaluation: directly from the renders, or through the simulated devices.

*Direct* (the default for the scanner methods ``cmd``, ``emd``, ``euclidean``, ``psd``):
the part is rendered (``sim.render_scanner``, cached) and the noise the simulated
scanner adds is added here by the very same function,
:func:`sim.devices.scanner.acquire_counts`, so the counts are bit for bit those the
:class:`~sim.devices.scanner.ScannerSimulator` would stream for the same generator
(``tests/evaluation`` checks this against a scan over TCP). It skips the wire, which
is what makes lots of hundreds of parts affordable on two cores. The PSD means get
the shot-noise model of :class:`~station.evaluation.suite.NoiseModel`.

*Devices*: the method's own ``teach``/``acquire`` through the drivers against a
:class:`sim.bench.SimBench` — the only way for methods whose acquisition is a
sequence of emitter patterns (camera and light-field-generator methods), and
available for the scanner methods too (``--acquire devices``).

Design choice: one :class:`Acquirer` per run holds an in-memory render cache keyed by
scene hash and setup, so CMD, EMD, Euclidean and PSD of one part share one render
and — with the same seed — one noise draw: they are compared on identical data.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

import sim
from drivers.base import DeviceSet
from sim.devices.scanner import acquire_counts
from sim.scene import Scene
from station.evaluation.suite import NoiseModel
from station.fixtures import SimFixture
from station.inspection.methods.base import Acquisition, MethodContext

__all__ = ["DIRECT_METHODS", "Acquirer", "DeviceSession", "camera_acquisition",
           "scanner_acquisition"]

#: Methods whose acquisition the evaluation can reproduce from a render.
DIRECT_METHODS = frozenset({"cmd", "emd", "euclidean", "psd"})

_SCANNER_KEYS = ("spatial", "field_mm", "angular", "max_angle_deg", "rays_per_beam",
                 "beam_diameter_mm")


def scanner_acquisition(scene: Scene, *overrides: dict[str, Any]) -> dict[str, Any]:
    """A recipe ``acquisition`` for the scanner: the scene's own optics, then ``overrides``.

    The field, detector range, beam and rays come from the scene's ``scanner`` block
    (the part decides the bench), the overrides set the speed settings (``spatial``,
    ``angular``).
    """
    s = scene.scanner
    out: dict[str, Any] = {"spatial": list(s.spatial), "field_mm": list(s.field_mm),
                           "angular": list(s.angular), "max_angle_deg": s.max_angle_deg,
                           "rays_per_beam": s.rays_per_beam,
                           "beam_diameter_mm": s.beam_diameter_mm}
    for o in overrides:
        out.update({k: (list(v) if isinstance(v, tuple) else v) for k, v in o.items()})
    return out


def camera_acquisition(scene: Scene, *overrides: dict[str, Any]) -> dict[str, Any]:
    """A recipe ``acquisition`` for the camera methods: the scene's pixel pitch, then overrides."""
    out: dict[str, Any] = {"pixel_mm": scene.camera.pixel_mm}
    for o in overrides:
        out.update(o)
    return out


class Acquirer:
    """Direct acquisitions with a shared render cache (see the module docstring)."""

    def __init__(self, noise: NoiseModel, *, cache: bool = True) -> None:
        self.noise = noise
        self.cache = cache
        self._renders: dict[tuple, Any] = {}
        self.render_s = 0.0

    def render(self, scene: Scene, acquisition: dict[str, Any]) -> sim.ScannerRender:
        setup = {k: (tuple(v) if isinstance(v, list) else v)
                 for k, v in acquisition.items() if k in _SCANNER_KEYS and v is not None}
        key = (scene.hash(), tuple(sorted(setup.items())))
        r = self._renders.get(key)
        if r is None:
            t0 = time.perf_counter()
            r = sim.render_scanner(scene, cache=self.cache, **setup)
            self.render_s += time.perf_counter() - t0
            if len(self._renders) > 64:  # bound memory on long sweeps
                self._renders.pop(next(iter(self._renders)))
            self._renders[key] = r
        return r

    def acquire(self, method: str, scene: Scene, acquisition: dict[str, Any],
                rng_key: tuple[int, ...], noise: NoiseModel | None = None,
                ) -> tuple[Acquisition, sim.ScannerRender]:
        """The acquisition ``method`` would get of ``scene``, and the render (ground truth).

        ``rng_key`` seeds the noise; give the same key to compare methods on one draw.
        """
        if method not in DIRECT_METHODS:
            raise ValueError(f"method {method!r} is not acquired directly; use DeviceSession")
        noise = noise or self.noise
        r = self.render(scene, acquisition)
        rng = np.random.default_rng(list(rng_key))
        meta = {"bit_depth": noise.bit_depth, "angular": list(r.angular),
                "max_angle_deg": r.max_angle_deg, "acquired": "direct"}
        if method == "psd":
            means = psd_with_noise(r, noise, rng)
            return Acquisition(data={"psd": means}, x_mm=r.x_mm, y_mm=r.y_mm, meta=meta), r
        counts = acquire_counts(r.deflection_map, rng, **noise.scanner_kwargs())  # type: ignore[arg-type]
        return Acquisition(data={"deflection_map": counts}, x_mm=r.x_mm, y_mm=r.y_mm,
                           meta=meta), r


def psd_with_noise(r: Any, noise: NoiseModel, rng: np.random.Generator) -> np.ndarray:
    """PSD means (M, N, 2) with shot-noise-limited position noise (see :class:`NoiseModel`)."""
    w = np.asarray(r.psd, np.float64)
    if noise.psd_noise_scale == 0:
        return w.astype(np.float32)
    power = np.maximum(np.asarray(r.intensity, np.float64), 1.0 / noise.full_well_e)
    sigma = (noise.psd_noise_scale * math.tan(math.radians(r.max_angle_deg))
             / np.sqrt(noise.full_well_e * power))
    return (w + rng.standard_normal(w.shape) * sigma[..., None]).astype(np.float32)


class DeviceSession:
    """A running :class:`sim.bench.SimBench` with connected drivers for one method.

    Use as ``async with DeviceSession(method, noise, seed=...) as s: acq = await
    s.acquire(scene, recipe)``.

    Raises
    ------
    ValueError
        From ``SimBench`` when it cannot simulate a device kind the method needs.
    """

    def __init__(self, method: Any, noise: NoiseModel, first_part: Scene, *, seed: int = 0,
                 cache: bool = True) -> None:
        from sim.bench import SimBench

        self.method = method
        self.noise = noise
        self.first_part = first_part
        # As ``station inspect`` does: one bench with the simulators the method needs.
        self.bench = SimBench(seed=seed, devices=tuple(method.devices) or ("scanner",),
                              cache=cache)
        self.ctx: MethodContext | None = None

    async def __aenter__(self) -> DeviceSession:
        await self.bench.start()
        drivers = DeviceSet()
        try:
            if self.bench.scanner_sim is not None:
                kw = self.noise.scanner_kwargs()
                kw.pop("bit_depth")  # the simulator's ADC is fixed at construction
                self.bench.scanner_sim.noise = kw
            self.bench.place_part(self.first_part)
            prime = getattr(self.bench, "prime", None)
            if prime is not None:  # the simulated camera reports its size from a render
                await prime()
            drivers = DeviceSet(self.bench.make_drivers())
            missing = set(self.method.devices) - set(drivers)
            if missing:
                raise ValueError(f"the simulator bench cannot serve {sorted(missing)} for "
                                 f"method {self.method.name!r}")
            await drivers.connect_all(timeout_s=10.0)
            self.ctx = MethodContext(devices=drivers, fixture=SimFixture(self.bench))
        except BaseException:
            await self._close(drivers)
            raise
        return self

    async def _close(self, drivers: DeviceSet) -> None:
        await drivers.make_safe_all()
        await drivers.close_all()
        await self.bench.stop()

    async def __aexit__(self, *exc: object) -> None:
        await self._close(DeviceSet(self.ctx.devices) if self.ctx is not None else DeviceSet())

    async def teach(self, recipe: Any) -> dict[str, np.ndarray]:
        async def progress(done: int, total: int, text: str) -> None:
            return None

        assert self.ctx is not None, "use DeviceSession as 'async with'"
        taught = await self.method.teach(self.ctx, recipe, progress)
        # The station hands the prepared recipe's taught data to acquire (inverse-lf
        # shows the taught light field before its snap).
        self.ctx.taught = dict(taught)
        return taught

    async def acquire(self, scene: Scene, recipe: Any) -> Acquisition:
        self.bench.place_part(scene)
        if getattr(self.bench, "psd_sim", None) is not None:
            # Constant σ at full power: the PSD simulator has no per-sample intensity.
            tan_max = math.tan(math.radians(float(
                recipe.acquisition.get("max_angle_deg") or scene.scanner.max_angle_deg)))
            self.bench.psd_sim.noise_std = (self.noise.psd_noise_scale * tan_max
                                            / math.sqrt(self.noise.full_well_e))
        return await self.method.acquire(self.ctx, recipe)

    def truth(self) -> Any:
        """The render of the part just acquired (ground truth), where the bench keeps one."""
        return getattr(self.bench, "last_truth_render", None) or self.bench.last_render
