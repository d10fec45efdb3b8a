"""Per-job memory estimate, checked against ``jobs.memory_budget_mb`` before work starts.

A recipe and a part decide how large an acquisition is; a job whose estimate exceeds
the budget is refused when it is submitted (and a recipe when it is prepared) with a
422 naming the estimate, the budget and the sizes that drive it, instead of growing
the daemon's memory until the acquisition timeout (issue 14).

The estimate is an upper-bound style model of the arrays a job holds at once, not a
measurement:

* scanner methods (``scanner`` among the method's devices): the deflection map
  ``M·N·J·K`` float32 values (lines × points × detector bins), held by the acquisition,
  the processing (``PROCESS_COPIES`` map-sized working arrays) and, in simulator mode,
  the render and the simulator's noisy copy (``SIM_COPIES``); ``J×K`` from the recipe,
  else the scanner's INFO, else the scene's ``scanner.angular``;
* camera methods: ``n_images`` float32 frames of ``H×W`` pixels (the camera's sensor: the
  scene's ``camera.shape`` in simulator mode, the device's INFO on hardware), plus in
  simulator mode the transport render (``SIM_BYTES_PER_SAMPLE`` per camera sample).

Where a size cannot be known before the acquisition (hardware camera without INFO),
that part counts 0 and the acquisition's own timeout still applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from station.errors import InvalidRequestError

__all__ = ["BudgetExceededError", "Estimate", "check", "estimate"]

MIB = 1 << 20
PROCESS_COPIES = 3  # map-sized working arrays of the processing (gradients, scores)
SIM_COPIES = 2  # the bench's render and the scanner simulator's noisy stream
SIM_BYTES_PER_SAMPLE = 24  # camera render: index, weight, row per sample (COO → CSR)
FIXED_BYTES = 8 * MIB  # masks, labels, artifacts, Python objects of one job


class BudgetExceededError(InvalidRequestError):
    default_code = "memory_budget_exceeded"


@dataclass(frozen=True)
class Estimate:
    """Bytes one job needs at once and the sizes that drive it."""

    bytes: int
    sizes: dict[str, Any] = field(default_factory=dict)

    @property
    def mib(self) -> float:
        return self.bytes / MIB


def _maybe_pair(value: Any) -> tuple[int, int] | None:
    if value is None:
        return None
    try:
        a, b = (int(v) for v in value)
    except (TypeError, ValueError):
        return None
    return (max(a, 1), max(b, 1))


def _pair(value: Any, default: tuple[int, int]) -> tuple[int, int]:
    return _maybe_pair(value) or default


def _get(obj: Any, key: str) -> Any:
    if isinstance(obj, dict):
        return obj.get(key)
    return getattr(obj, key, None)


def _info(device: Any) -> Any:
    try:
        return device.info if device is not None else None
    except Exception:  # not connected: the size is not known yet
        return None


def _acquisition(recipe: Any) -> dict[str, Any]:
    acq = recipe.acquisition
    if hasattr(acq, "model_dump"):  # typed per-method parameters
        acq = acq.model_dump()
    return dict(acq) if isinstance(acq, dict) else {}


def _scanner(recipe: Any, scene: Any, devices: dict[str, Any], simulated: bool) -> Estimate:
    acq = _acquisition(recipe)
    spatial = _pair(acq.get("spatial"), (128, 128))
    angular = _maybe_pair(acq.get("angular"))
    if angular is None:
        info = _info(devices.get("scanner"))
        if info is not None and not simulated:
            angular = _maybe_pair(getattr(info, "angular", None))
    if angular is None and scene is not None:
        angular = _maybe_pair(scene.scanner.angular)
    angular = angular or (9, 9)
    values = spatial[0] * spatial[1] * angular[0] * angular[1]
    copies = 1 + PROCESS_COPIES + (SIM_COPIES if simulated else 0)
    total = values * 4 * copies + spatial[0] * spatial[1] * 64 + FIXED_BYTES
    return Estimate(total, {"spatial": list(spatial), "angular": list(angular),
                            "map_values": values, "copies": copies})


def _n_images(method: str, acq: dict[str, Any], display: tuple[int, int]) -> int:
    if method.startswith("ltm"):
        blocks = _pair(acq.get("blocks"), (15, 15))
        n = blocks[0] * blocks[1]
        return 2 ** math.ceil(math.log2(n + 1)) + 2  # Hadamard-type multiplexing
    if method.startswith("schlieren"):
        angular = _pair(acq.get("angular"), (9, 9))
        return angular[0] * angular[1] + 2
    if method == "inverse-lf":
        return 4 * math.ceil(math.log2(max(display))) + 4  # Gray-code sequences, x and y
    return 4  # single-image methods: image, dark, reference, score


def _camera(recipe: Any, scene: Any, devices: dict[str, Any], simulated: bool) -> Estimate:
    acq = _acquisition(recipe)
    shape = spp = None
    if scene is not None and simulated:
        shape, spp = tuple(scene.camera.shape), int(scene.camera.samples_per_pixel)
    else:
        info = _info(devices.get("camera"))
        w, h = _get(info, "width"), _get(info, "height")
        if isinstance(w, int) and isinstance(h, int):
            shape = (h, w)
    if shape is None:
        return Estimate(FIXED_BYTES, {"camera_shape": None})
    display = (600, 600)
    if scene is not None:
        display = tuple(scene.emitters.lfg.display)
    n = _n_images(recipe.method, acq, display)
    pixels = shape[0] * shape[1]
    total = pixels * 4 * (n + 1 + PROCESS_COPIES) + FIXED_BYTES
    if simulated and spp:
        total += pixels * spp * SIM_BYTES_PER_SAMPLE
    return Estimate(total, {"camera_shape": list(shape), "images": n,
                            "samples_per_pixel": spp})


def estimate(recipe: Any, *, scene: Any = None, devices: dict[str, Any] | None = None,
             simulated: bool = False) -> Estimate:
    """The memory one job of ``recipe`` on part ``scene`` needs at once (bytes).

    Parameters
    ----------
    recipe : Recipe
        ``method`` and ``acquisition`` decide the sizes.
    scene : sim.scene.Scene, optional
        The simulated part (simulator mode): its setups give the sizes a recipe leaves out.
    devices : dict, optional
        The connected drivers by kind (their INFO gives hardware sizes).
    simulated : bool
        Count the simulator's renders too.
    """
    from station.inspection.methods import get_method

    kinds = set(get_method(recipe.method).devices)
    devices = devices or {}
    if "scanner" in kinds:
        return _scanner(recipe, scene, devices, simulated)
    if "camera" in kinds:
        return _camera(recipe, scene, devices, simulated)
    return Estimate(FIXED_BYTES, {})


def check(recipe: Any, budget_mb: float, what: str, **kw: Any) -> Estimate:
    """:func:`estimate` and refuse above ``budget_mb``.

    Raises
    ------
    BudgetExceededError
        (HTTP 422) naming the estimate, the budget and the sizes.
    """
    est = estimate(recipe, **kw)
    if est.mib > budget_mb:
        sizes = ", ".join(f"{k} {v}" for k, v in est.sizes.items() if v is not None)
        raise BudgetExceededError(
            f"{what} with recipe {recipe.id!r} needs about {est.mib:.0f} MiB ({sizes}), more "
            f"than the per-job memory budget of {budget_mb:.0f} MiB",
            device="jobs",
            hint="scan fewer points or angular bins (acquisition.spatial/angular), use a "
            "smaller camera image, or raise jobs.memory_budget_mb")
    return est
