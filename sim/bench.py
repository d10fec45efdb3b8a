"""The simulated bench: the part under the devices and the device simulators around it.

:class:`SimBench` holds the current scene, starts the device simulators on
127.0.0.1 (the scanner over TCP or a pty, the PSD over Modbus TCP), hands the
real drivers their URLs, places parts, and injects faults. The station uses it
in simulator mode and ``station inspect`` uses it offline; both then talk to
the devices only through the drivers, over the wire protocols.

Design choices:

* The scanner simulator asks for the part's render at every START, inside its
  protocol handler; ray tracing there would stall the event loop, so the
  station first calls :meth:`prepare_scanner` (renders in a worker thread, or
  loads the render cache) and the provider hands out that render.
* On hardware the optics (angular bins, detector range, field) are fixed by
  the device; in simulation the recipe's acquisition settings configure the
  simulated optics, so one bench serves tiny test recipes and headlamp-size
  benchmarks. Changing the angular grid changes the scanner's INFO; the driver
  picks it up on its next ``connect``.
* The PSD simulator is fed the same render at every scanner START (the
  ``on_scan_start`` hook), so a PSD read always matches the scan it belongs to.
* The camera and the light-field generator share the bench: the simulated
  camera images ``T · p`` of the current part's transport render, with ``p``
  the generator's display when the recipe's emitter is the LFG
  (:meth:`prepare_camera`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
from pathlib import Path
from typing import Any

from sim.scene import Scene, SceneError, load_scene, scene_file

__all__ = ["SimBench"]

log = logging.getLogger("sim.bench")

_SETUP_KEYS = ("angular", "field_mm", "max_angle_deg", "rays_per_beam", "beam_diameter_mm",
               "sampling", "fresnel")


class SimBench:
    """Current part, simulators and fault injection for the simulated station.

    Parameters
    ----------
    scenes_dir : Path, optional
        Where scene names are looked up (``<name>.yaml``); default ``config/scenes``.
    seed : int
        Seed of every simulator's noise.
    devices : tuple of str
        Which simulators to start: ``"scanner"``, ``"psd"``, ``"camera"``, ``"lfg"``.
    scanner_transport : {"tcp", "pty"}
    names_only : bool
        Scenes given as text are names in ``scenes_dir`` only (never paths nor YAML
        text); what a server takes from its clients. Dicts and Scenes pass as before.
    """

    def __init__(
        self,
        *,
        scenes_dir: Path | None = None,
        seed: int = 0,
        devices: tuple[str, ...] = ("scanner", "psd"),
        scanner_transport: str = "tcp",
        cache: bool = True,
        names_only: bool = False,
    ) -> None:
        unknown = set(devices) - {"scanner", "psd", "camera", "lfg", "light"}
        if unknown:
            raise ValueError(f"SimBench cannot simulate {sorted(unknown)}; it serves scanner, "
                             "psd, camera, lfg, light")
        if scanner_transport not in ("tcp", "pty"):
            raise ValueError(f"scanner_transport must be 'tcp' or 'pty', got {scanner_transport!r}")
        self.scenes_dir = Path(scenes_dir) if scenes_dir else None
        self.seed = seed
        self.kinds = tuple(devices)
        self.scanner_transport = scanner_transport
        self.cache = cache
        self.names_only = names_only
        self.current_scene: Scene | None = None
        self.scanner_sim: Any = None
        self.psd_sim: Any = None
        self.scanner_url: str | None = None
        self.psd_address: tuple[str, int] | None = None
        self.camera_sim: Any = None
        self.lfg_sim: Any = None
        self.lfg_url: str | None = None
        self.light_sim: Any = None
        self.light_url: str | None = None
        self.camera_render: Any = None
        self._camera_key: Any = None
        self.running = False
        self.setup: dict[str, Any] = {}
        self.last_render: Any = None
        self._prepared: tuple[Any, Any] | None = None  # (key, render)
        self._render_lock = asyncio.Lock()
        self.parts_placed = 0
        self._described: tuple[Scene, str] | None = None  # (scene, its hash)

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        if self.running:
            return
        if "scanner" in self.kinds:
            from sim.devices.scanner import ScannerSimulator

            self.scanner_sim = ScannerSimulator(self._render_provider, seed=self.seed,
                                                angular=(3, 3))
            if self.scanner_transport == "tcp":
                self.scanner_url = await self.scanner_sim.serve_tcp()
            else:
                self.scanner_url = await self.scanner_sim.serve_pty()
        if "psd" in self.kinds:
            from sim.devices.psd import PsdSimulator

            self.psd_sim = PsdSimulator(seed=self.seed, noise_std=2e-4)
            self.psd_address = await self.psd_sim.serve_tcp()
            if self.scanner_sim is not None:
                self.scanner_sim.on_scan_start(
                    lambda render, config: self.psd_sim.load(render.psd))
                # The PSD hangs on the scanner's DAQ too (protocol 2): its LINE frames can
                # carry the very means the PSD serves over Modbus for the same scan.
                self.scanner_sim.psd_source = lambda render, config: self.psd_sim.means
        if "lfg" in self.kinds:
            from sim.devices.lfg import LfgSimulator
            from sim.scene import LfgEmitter

            em = LfgEmitter()  # the scenes' default generator (config/scenes/README.md)
            self.lfg_sim = LfgSimulator(display=em.display, lens_grid=em.lens_grid,
                                        lens_pitch_px=em.pitch_mm / em.display_pixel_mm,
                                        f_ml_mm=em.f_ml_mm, seed=self.seed)
            self.lfg_url = await self.lfg_sim.start()
        if "light" in self.kinds:
            from sim.devices.light import LightSimulator

            # the scenes' default dark-field set has 20 sources; a scene with another
            # set re-sizes the controller when its render is prepared (_match_light)
            self.light_sim = LightSimulator(channels=20, seed=self.seed)
            self.light_url = await self.light_sim.start()
        if "camera" in self.kinds:
            import numpy as np

            from sim.devices.camera import SimCamera

            def pattern():
                # The generator is the light source only behind the "lfg" setup; the
                # other emitters are one always-on source.
                render = self.camera_render
                if render is not None and render.emitter_kind == "darkfield":
                    # one column per dark-field source: the controller's outputs
                    if self.light_sim is None:
                        return np.zeros(render.emitter_shape[1], np.float32)
                    return self.light_sim.output[: render.emitter_shape[1]]
                if self.lfg_sim is not None and render is not None \
                        and render.emitter_kind in ("lfg", "display", "schlieren"):
                    return self.lfg_sim.display
                return np.ones(1, np.float32)

            self.camera_sim = SimCamera(self._camera_provider, pattern, seed=self.seed)
        self.running = True

    def _camera_provider(self) -> Any:
        if self.camera_render is None:
            raise RuntimeError("no camera render prepared; the method must call "
                               "bench.prepare_camera(emitter) before snapping")
        return self.camera_render

    async def prime(self) -> None:
        """Make the placed part visible to every simulator before the drivers connect
        (the simulated camera reports its sensor size from the current render)."""
        if self.camera_sim is not None and self.camera_render is None:
            await self.prepare_camera("area")

    async def prepare_camera(self, emitter: str) -> Any:
        """Render (or load from cache) the transport matrix of the current part with
        ``emitter`` behind it, in a worker thread; snaps then image this part."""
        if self.current_scene is None:
            raise RuntimeError("no part placed on the bench; call place_part first")
        import sim

        key = (self.current_scene.hash(), emitter)
        async with self._render_lock:
            if self._camera_key != key:
                self.camera_render = await asyncio.to_thread(
                    sim.render_camera, self.current_scene, emitter=emitter, cache=self.cache)
                self._camera_key = key
                self._match_display(emitter)
                self._match_light(emitter)
        self.last_render = self.camera_render
        return self.camera_render

    def _match_light(self, emitter: str) -> None:
        """The light controller has one output per source of the scene's dark-field set."""
        if self.light_sim is None or emitter != "darkfield":
            return
        n = int(self.camera_render.emitter_shape[1])
        if self.light_sim.channels != n:
            self.light_sim.set_channels(n)

    def _match_display(self, emitter: str) -> None:
        """One display app drives the generator, the plain display (transport matrices)
        and the schlieren collimator's display: serve the geometry of the setup in use."""
        if self.lfg_sim is None or emitter not in ("lfg", "display", "schlieren"):
            return
        shape = tuple(self.camera_render.emitter_shape)
        if tuple(self.lfg_sim.shape) == shape:
            return
        info = self.camera_render.emitter
        if emitter == "lfg":
            self.lfg_sim.set_geometry(shape, tuple(info["lens_grid"]),
                                      float(info["lens_pitch_px"]), float(info["f_ml_mm"]))
        else:
            self.lfg_sim.set_geometry(shape, (1, 1), float(max(shape)), 1.0)

    async def stop(self) -> None:
        for sim in (self.light_sim, self.lfg_sim, self.psd_sim, self.scanner_sim):
            if sim is not None:
                await sim.close()
        self.running = False

    async def __aenter__(self) -> SimBench:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def make_drivers(self) -> dict[str, Any]:
        """Unconnected drivers for the running simulators, keyed by kind."""
        out: dict[str, Any] = {}
        if self.scanner_url is not None:
            from drivers.scanner import ScannerDevice

            # The simulator draws a whole scan's noise at START (seconds for a headlamp-size
            # map on a busy machine), which a real scanner does not: wait longer for its ACK.
            out["scanner"] = ScannerDevice.from_url(self.scanner_url, line_timeout_s=30.0)
        if self.psd_address is not None:
            from drivers.psd import PsdDevice

            # The simulated PSD answers pipelined requests in order with no limit on how
            # many are outstanding: the driver's most, 64 in flight (the default for an
            # unknown PSD is 8), reads a headlamp map with about a third of the CPU of 8
            # (docs/benchmarks.md, "Cycle time (issue 17)", fourth round).
            out["psd"] = PsdDevice.tcp(*self.psd_address, window=64)
        if self.lfg_url is not None:
            from drivers.lfg import LfgClient

            out["lfg"] = LfgClient.from_url(self.lfg_url, timeout_s=5.0)
        if self.light_url is not None:
            from drivers.light import LightController

            out["light"] = LightController.from_url(self.light_url, timeout_s=2.0)
        if self.camera_sim is not None:
            # GenICam has no wire to simulate here: SimCamera implements the Camera
            # protocol itself (design.md, drivers.camera).
            out["camera"] = self.camera_sim
        return out

    # ------------------------------------------------------------------ parts
    def resolve(self, scene: str | dict | Scene | Path) -> Scene:
        """Load ``scene`` (a name in ``scenes_dir``, a path, YAML text, a dict or a Scene).

        ``"name#k"`` is part ``k`` of the scene's lot (:meth:`sim.scene.Scene.instance`).

        Raises
        ------
        SceneError
            A ``ValueError`` naming the missing file or the bad key.
        """
        if self.names_only and not isinstance(scene, dict | Scene | str):
            raise SceneError(f"a scene is a name or an inline mapping, got "
                             f"{type(scene).__name__}", key="<scene>")
        if isinstance(scene, str) and "#" in scene and "\n" not in scene:
            # "name#k": part k of the scene's lot (seeded manufacturing variation).
            base, _, k = scene.rpartition("#")
            if not k.isdigit():
                raise SceneError(f"scene {scene!r}: the part number after '#' must be an "
                                 "integer", key="<name>")
            if len(k) > 9:
                raise SceneError(f"scene {scene[:80]!r}: the part number after '#' has more "
                                 "than 9 digits", key="<name>")
            return self.resolve(base).instance(int(k))
        if isinstance(scene, str) and self.names_only:
            return load_scene(scene_file(scene, self.scenes_dir))
        if isinstance(scene, str) and self.scenes_dir is not None and "\n" not in scene:
            path = self.scenes_dir / f"{scene.removesuffix('.yaml')}.yaml"
            if path.is_file():
                return load_scene(path)
        if isinstance(scene, str) and "\n" not in scene and ":" not in scene:
            try:
                return load_scene(scene)
            except SceneError:
                where = self.scenes_dir or "config/scenes"
                raise SceneError(f"no scene named {scene!r} in {where}", key="<file>") from None
        return load_scene(scene)

    def place_part(self, scene: str | dict | Scene | Path) -> dict[str, Any]:
        """Put ``scene`` under the devices; returns :meth:`describe` of it."""
        self.current_scene = self.resolve(scene)
        self.parts_placed += 1
        return self.describe()

    def describe(self) -> dict[str, Any]:
        s = self.current_scene
        if s is not None and (self._described is None or self._described[0] is not s):
            # Scenes are frozen: hash each once (``GET /system`` is polled while jobs run).
            self._described = (s, s.hash())
        return {
            "name": s.name if s else None,
            "hash": self._described[1] if s is not None and self._described else None,
            "defects": [
                {"name": n, "kind": d.kind, "center_mm": list(d.center_mm)[:2]}
                if hasattr(d, "center_mm") else {"name": n, "kind": d.kind}
                for n, d in zip(s.defect_names(), s.defects, strict=True)
            ] if s else [],
            "setup": dict(self.setup),
            "devices": list(self.kinds),
            "scanner_url": self.scanner_url,
            "psd_address": list(self.psd_address) if self.psd_address else None,
            "lfg_url": self.lfg_url,
            "light_url": self.light_url,
        }

    # ------------------------------------------------------------------ acquisition
    def _setup_for(self, lines: int, points: int, setup: dict[str, Any]) -> dict[str, Any]:
        clean = {k: (tuple(v) if isinstance(v, list) else v) for k, v in setup.items()
                 if k in _SETUP_KEYS and v is not None}
        return {"spatial": (int(lines), int(points)), **clean}

    async def prepare_scanner(self, lines: int, points: int, **setup: Any) -> Any:
        """Render (or load from cache) the current part for a scan of ``lines`` × ``points``
        with the recipe's optics, in a worker thread; configure the simulated scanner's
        angular grid and range to match. Returns the render (ground truth included)."""
        if self.current_scene is None:
            raise RuntimeError("no part placed on the bench; call place_part first")
        import sim

        full = self._setup_for(lines, points, setup)
        key = (self.current_scene.hash(), tuple(sorted(full.items())))
        async with self._render_lock:
            if self._prepared is None or self._prepared[0] != key:
                scene = self.current_scene
                render = await asyncio.to_thread(sim.render_scanner, scene, cache=self.cache,
                                                 **full)
                self._prepared = (key, render)
            render = self._prepared[1]
        self.setup = {k: list(v) if isinstance(v, tuple) else v for k, v in full.items()}
        self.last_render = render
        if self.scanner_sim is not None:
            self._set_scanner_optics(tuple(render.angular), float(render.max_angle_deg))
        return render

    def _set_scanner_optics(self, angular: tuple[int, int], max_angle_deg: float) -> None:
        sim = self.scanner_sim
        if sim.angular == angular and sim.info.max_angle_deg == max_angle_deg:
            return
        sim.angular = angular
        sim.info = dataclasses.replace(sim.info, bins_j=angular[0], bins_k=angular[1],
                                       max_angle_deg=max_angle_deg)

    def _render_provider(self, lines: int, points: int) -> Any:
        if self._prepared is not None:
            render = self._prepared[1]
            if render.deflection_map.shape[:2] == (lines, points):
                return render
        # Not prepared (a client drove the scanner directly): render here, blocking.
        import sim

        log.warning("scanner START without prepare_scanner: rendering in the event loop")
        full = self._setup_for(lines, points, {**self.setup, "angular": self.scanner_sim.angular})
        render = sim.render_scanner(self.current_scene, cache=self.cache, **full)
        self.last_render = render
        return render

    def set_scanner_noise(self, **noise: float) -> dict[str, float]:
        """Change the scanner's acquisition (``acquire_counts`` keywords: ``full_well_e``,
        ``read_noise_counts``, ``laser_drift``, ``laser_power`` — an ageing laser, a
        degrading detector) from the next scan on; returns the new settings."""
        if self.scanner_sim is None:
            raise ValueError(f"no scanner simulator on this bench (running: {self.kinds})")
        self.scanner_sim.noise = {**self.scanner_sim.noise, **noise}
        return dict(self.scanner_sim.noise)

    # ------------------------------------------------------------------ faults
    def inject_fault(self, device: str, kind: str, **kwargs: Any) -> Any:
        """Arm a fault on a simulator (``scanner``: see ``sim.devices.scanner.FAULT_KINDS``)."""
        target = {"scanner": self.scanner_sim, "psd": self.psd_sim, "camera": self.camera_sim,
                  "lfg": self.lfg_sim, "light": self.light_sim}.get(device)
        if target is None:
            raise ValueError(f"no {device!r} simulator on this bench (running: {self.kinds})")
        return target.faults.add(kind, **kwargs)
