"""The station's system state machine (OPC UA for Machine Vision, OPC 40100-1).

States::

    Preoperational ──start──▶ Operational{Initialized ──prepare──▶ Ready
                                          Ready ──job──▶ SingleExecution ──done──▶ Ready
                                          Ready ──continuous──▶ ContinuousExecution ──stop──▶ Ready}
    any ──halt──▶ Halted ──reset──▶ Preoperational→…      any ──fault──▶ Error ──reset──▶ …

Error is entered when a device faults; it holds active *conditions* (code,
text, device) and is left by ``reset`` only once every condition is cleared
(the fault is gone). Every transition publishes a ``StateChanged`` event.

Design choice: transitions are a table checked in one place
(:meth:`StateMachine.require`); routes ask before they act and a forbidden
action raises :class:`~station.errors.StateError` (HTTP 409 naming the state).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from station.errors import StateError

__all__ = ["ACTIONS", "Condition", "State", "StateMachine"]


class State(StrEnum):
    PREOPERATIONAL = "Preoperational"
    INITIALIZED = "Initialized"
    READY = "Ready"
    SINGLE_EXECUTION = "SingleExecution"
    CONTINUOUS_EXECUTION = "ContinuousExecution"
    HALTED = "Halted"
    ERROR = "Error"

    @property
    def operational(self) -> bool:
        return self in _OPERATIONAL


_OPERATIONAL = {
    State.INITIALIZED,
    State.READY,
    State.SINGLE_EXECUTION,
    State.CONTINUOUS_EXECUTION,
}
_RUNNING = {State.READY, State.SINGLE_EXECUTION, State.CONTINUOUS_EXECUTION}

#: action → states it is allowed in.
ACTIONS: dict[str, set[State]] = {
    "prepare": {State.INITIALIZED, State.READY},
    "run_job": _RUNNING,
    "start_continuous": {State.READY, State.SINGLE_EXECUTION},
    "stop_continuous": {State.CONTINUOUS_EXECUTION},
    "abort": _RUNNING,
    "halt": _OPERATIONAL | {State.PREOPERATIONAL, State.ERROR},
    "reset": {State.HALTED, State.ERROR},
    "place_part": set(State),
    "edit_recipe": {State.PREOPERATIONAL, State.INITIALIZED, State.READY, State.HALTED},
}


@dataclass
class Condition:
    """An active fault (OPC 40100 condition): stable ``code``, human ``text``, the ``device``."""

    code: str
    text: str
    device: str | None
    since: float = field(default_factory=time.time)

    def to_dict(self) -> dict[str, Any]:
        return {"code": self.code, "text": self.text, "device": self.device, "since": self.since}


class StateMachine:
    """Current state, active conditions, and the one place transitions are checked.

    ``on_change(old, new, why)`` is called on every transition (the event bus hooks it).
    """

    def __init__(self, on_change: Callable[[State, State, str], None] | None = None) -> None:
        self.state = State.PREOPERATIONAL
        self.conditions: list[Condition] = []
        self._on_change = on_change
        self.changed_at = time.time()

    def allowed(self, action: str) -> bool:
        return self.state in ACTIONS[action]

    def require(self, action: str) -> None:
        """Raise :class:`StateError` (409) when ``action`` is forbidden now."""
        if not self.allowed(action):
            raise StateError(action.replace("_", " "), self.state.value,
                             sorted(s.value for s in ACTIONS[action]))

    def to(self, new: State, why: str = "") -> None:
        old = self.state
        if old is new:
            return
        self.state = new
        self.changed_at = time.time()
        if self._on_change is not None:
            self._on_change(old, new, why)

    # --- transitions with their own rules -------------------------------------------------
    def initialized(self, *, any_prepared: bool) -> None:
        self.to(State.READY if any_prepared else State.INITIALIZED, "devices connected")

    def fault(self, code: str, text: str, device: str | None) -> None:
        """Enter Error with an active condition (repeated faults add conditions)."""
        if not any(c.code == code and c.device == device for c in self.conditions):
            self.conditions.append(Condition(code, text, device))
        self.to(State.ERROR, f"{device or 'station'}: {text}")

    def clear(self, device: str | None = None) -> None:
        """The fault on ``device`` (all when ``None``) is gone."""
        self.conditions = [
            c for c in self.conditions if device is not None and c.device != device
        ]

    def idle_state(self, *, any_prepared: bool) -> State:
        return State.READY if any_prepared else State.INITIALIZED

    def snapshot(self) -> dict[str, Any]:
        return {
            "state": self.state.value,
            "operational": self.state.operational,
            "since": self.changed_at,
            "conditions": [c.to_dict() for c in self.conditions],
            "allowed_actions": sorted(a for a in ACTIONS if self.allowed(a)),
        }
