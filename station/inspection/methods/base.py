"""What an inspection method is, and the registry that finds one by name.

A method is the part of an inspection that depends on the measurement
principle: which devices it drives, what it teaches, how it acquires, and how
it turns raw data into one score image. Everything after the score image —
segmentation, ISO 10110 grading, tolerance, verdict — is common and lives in
:mod:`station.inspection.decide`, so the daemon and ``station inspect`` judge every method
the same way.

Design choice: methods are small classes registered by name in a plain dict
filled at import time by :func:`register` (one module per method family under
``station/inspection/methods/``; :mod:`station.inspection.methods` imports them all).
``acquire`` and
``teach`` are ``async`` because they talk to devices; ``process`` is a pure,
blocking function the station runs through :func:`asyncio.to_thread` so the
next part can be acquired while the current one is processed.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from dataclasses import InitVar, dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from station.inspection.params import MethodParams

if TYPE_CHECKING:
    from station.fixtures import Fixture
    from station.inspection.recipes import Recipe
    from station.settings import Settings

__all__ = [
    "Acquisition",
    "Method",
    "MethodContext",
    "Processed",
    "Progress",
    "Untaught",
    "register",
]

#: ``progress(done, total, text)`` — awaited by teach steps so a client sees how far it got.
Progress = Callable[[int, int, str], Awaitable[None]]

DEVICE_KINDS = ("scanner", "psd", "camera", "lfg", "light")


@dataclass
class MethodContext:
    """Everything a method may use while it teaches or acquires.

    Attributes
    ----------
    devices : dict[str, Any]
        Connected drivers by kind (``"scanner"``: :class:`drivers.scanner.ScannerDevice`,
        ``"psd"``: :class:`drivers.psd.PsdDevice`, ``"camera"``: a
        :class:`drivers.camera.Camera`, ``"lfg"``: :class:`drivers.lfg.LfgClient`).
        Only the kinds the station has configured are present.
    fixture : Fixture
        What handles the part (:mod:`station.fixtures`): presents teach parts, prepares
        the optics for the method, says what display to expect. The simulator bench
        (:class:`~station.fixtures.SimFixture`) or the line
        (:class:`~station.fixtures.LineFixture`); methods never ask which.
    bench : SimBench, optional
        Init-only shorthand: ``bench=`` builds the fixture around a simulator bench
        (``None``: a line fixture).
    settings : Settings
        The station's validated settings.
    present : callable, optional
        ``await ctx.present(scene_name, "reference part")`` during teaching; see
        :meth:`present_part`.
    taught : dict[str, ndarray]
        The prepared recipe's taught data, set by the station before ``acquire``.
    """

    devices: dict[str, Any]
    bench: InitVar[Any] = None
    settings: Settings | None = None
    #: ``await present(scene, what)`` overrides the fixture's way of presenting a teach part.
    present: Callable[[str | None, str], Awaitable[None]] | None = None
    #: What the recipe was taught (empty while teaching starts); methods whose
    #: acquisition depends on it (the inverse light field to display) read it here.
    taught: dict[str, np.ndarray] = field(default_factory=dict)
    fixture: Fixture = None  # type: ignore[assignment]  # set in __post_init__

    def __post_init__(self, bench: Any) -> None:
        if self.fixture is None:
            from station.fixtures import fixture_for

            self.fixture = fixture_for(bench)

    async def present_part(self, scene: str | None, what: str) -> None:
        """Have a teach part (``scene`` in simulator mode) in place before acquiring it."""
        if self.present is not None:
            await self.present(scene, what)
        else:
            await self.fixture.present(scene, what)

    def device(self, kind: str) -> Any:
        """The connected driver of ``kind``; a clear error when it is not configured."""
        from drivers.errors import NotConnectedError

        try:
            return self.devices[kind]
        except KeyError:
            raise NotConnectedError(
                f"no {kind} is configured (configured: {sorted(self.devices) or 'none'})",
                device=kind,
                hint=f"add a '{kind}' entry under 'devices' in station.yaml or use simulator mode",
            ) from None


@dataclass
class Acquisition:
    """Raw data of one part, as the devices delivered it.

    Attributes
    ----------
    data : dict[str, ndarray]
        Named arrays, e.g. ``"deflection_map"`` uint16 (M, N, J, K), ``"psd"`` float32
        (M, N, 2), ``"image"`` uint16 (H, W).
    x_mm, y_mm : ndarray of shape (N,), (M,)
        Sample coordinates of the spatial grid, increasing.
    meta : dict
        Device settings and facts worth keeping with the result (exposure, bit depth, ...).
    timings_s : dict[str, float]
        At least ``"acquisition"`` (device busy time) and ``"transfer"`` (bytes to host).
    """

    data: dict[str, np.ndarray]
    x_mm: np.ndarray
    y_mm: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.data.values()))


@dataclass
class Processed:
    """The method's verdict-free output: one score image where defects are bright.

    Attributes
    ----------
    score : ndarray of shape (H, W), float32
        Inspection image (e.g. the deflection-map gradient norm).
    x_mm, y_mm : ndarray of shape (W,), (H,)
        Coordinates of the columns and rows in mm.
    mask : ndarray of shape (H, W), bool
        Pixels that may be judged (the part minus design features and edges).
    reason : str or None
        A global reason that decides the part on its own (e.g. ``"part missing"``);
        the decide step then answers NOK with this reason.
    threshold : ndarray of shape (H, W) or float or None
        A threshold the method derived itself (from taught statistics); ``None``
        lets the recipe's threshold strategy decide.
    images : dict[str, ndarray]
        Extra images worth keeping as artifacts (e.g. ``"intensity"``).
    reach_px : int
        Samples (4-neighbour steps) a score compares each sample with — 1 for a
        central-difference gradient: the decide step grows excluded zones by it, so a
        sample whose score sees into an excluded feature is not judged either.
    pose : pipeline.register.Pose or None
        The part's pose as the method registered it itself (the fusion methods, whose
        dark-field images show no outline): the decide step moves the taught statistics
        with it and reports it (:func:`station.inspection.registration.from_method`).
    beams : dict[str, ndarray]
        Per-beam measurements for lens metrology and defect classes
        (:mod:`station.inspection.lens`), where the method has them: ``"w"`` (H, W, 2)
        mean exit tangents, ``"power"`` (H, W) transmitted power relative to the free
        field, ``"spread"`` (H, W) the beam's angular RMS spread (tangent), ``"crossings"``
        (P, 4) bin-edge crossings (:func:`pipeline.optics.bin_crossings`).
    mask_gaps : bool
        ``mask`` is a set of judgeable pixels with gaps inside the part (the inverse light
        field's clearly lit pixels), not the part's outline: the recipe's edge margin is
        drawn along its closed outline, not round every gap
        (:func:`pipeline.segment.edge_band`).
    quality : dict[str, float]
        Figures of the acquisition itself, for the quality gate
        (:mod:`station.inspection.quality`): ``beam_power``, the median beam power over
        the field's unclipped samples as a fraction of full scale (the scanner methods).
    """

    score: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    mask: np.ndarray
    reason: str | None = None
    threshold: np.ndarray | float | None = None
    images: dict[str, np.ndarray] = field(default_factory=dict)
    reach_px: int = 0
    pose: Any = None
    mask_gaps: bool = False
    beams: dict[str, np.ndarray] = field(default_factory=dict)
    quality: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.score.ndim != 2:
            raise ValueError(f"score must be 2-D (H, W), got shape {self.score.shape}")
        h, w = self.score.shape
        if self.mask.shape != (h, w):
            raise ValueError(f"mask shape {self.mask.shape} differs from score shape {(h, w)}")
        if self.x_mm.shape != (w,) or self.y_mm.shape != (h,):
            raise ValueError(
                f"x_mm {self.x_mm.shape} / y_mm {self.y_mm.shape} do not match "
                f"score (H, W)={(h, w)}"
            )


@runtime_checkable
class Method(Protocol):
    """One inspection method (see ``docs/design.md``, "Station methods")."""

    name: ClassVar[str]
    devices: ClassVar[tuple[str, ...]]
    needs_teach: ClassVar[bool]
    #: The recipe's ``acquisition`` keys, validated at load and at ``PUT``
    #: (:class:`station.inspection.params.MethodParams`; a method without ``Params`` takes none).
    Params: ClassVar[type[MethodParams]]

    async def teach(
        self, ctx: MethodContext, recipe: Recipe, progress: Progress
    ) -> dict[str, np.ndarray]: ...

    async def acquire(self, ctx: MethodContext, recipe: Recipe) -> Acquisition: ...

    def process(
        self, acq: Acquisition, taught: dict[str, np.ndarray], recipe: Recipe
    ) -> Processed: ...


class Untaught:
    """Base of a method that teaches nothing: its score needs no reference."""

    needs_teach: ClassVar[bool] = False

    async def teach(self, ctx: MethodContext, recipe: Any, progress: Progress) -> dict:
        return {}


_REGISTRY: dict[str, type] = {}


def register(cls: Any) -> Any:
    """Class decorator: make ``cls`` findable by ``cls.name``.

    Raises
    ------
    ValueError
        When the class lacks ``name``/``devices``/``needs_teach`` or the name is taken
        by another class.
    """
    for attr in ("name", "devices", "needs_teach"):
        if not hasattr(cls, attr):
            raise ValueError(f"method class {cls.__qualname__} lacks the class attribute {attr!r}")
    unknown = set(cls.devices) - set(DEVICE_KINDS)
    if unknown:
        raise ValueError(f"method {cls.name!r} names unknown device kinds {sorted(unknown)}")
    existing = _REGISTRY.get(cls.name)
    if existing is not None and existing.__qualname__ != cls.__qualname__:
        raise ValueError(f"method name {cls.name!r} already registered by {existing.__qualname__}")
    _REGISTRY[cls.name] = cls
    return cls
