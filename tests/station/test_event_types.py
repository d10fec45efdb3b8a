"""Typed events (station/event_types.py): one model per event type the station publishes;
the bus validates every payload and sends the model's JSON form."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from station.event_types import EVENT_TYPES, payload
from station.events import EventBus

STATION = Path(__file__).resolve().parents[2] / "station"


def test_every_event_type_the_station_publishes_has_a_model():
    published = set()
    for path in STATION.rglob("*.py"):
        published |= set(re.findall(r"(?:publish|allocate)\(\s*(?:station,\s*)?\"([A-Za-z]+)\"",
                                    path.read_text()))
    assert published, "no publish calls found: the pattern is stale"
    assert published - set(EVENT_TYPES) == set()


def test_payloads_keep_their_shape():
    data = {"job_id": "j1", "part_id": "p1", "result_state": "Completed", "verdict": "OK",
            "reason": None}
    assert payload("ResultReady", data) == data
    assert payload("StationStopping", {}) == {}
    assert payload("LfgCalibrated", {}) == {}  # no stored calibration: an empty summary
    assert payload("SomethingNew", {"x": (1, 2)}) == {"x": (1, 2)}  # unknown: unchanged


@pytest.mark.parametrize(("type_", "data", "text"), [
    ("ResultReady", {"job_id": "j1", "part_id": "p1", "result_state": "Completed",
                     "verdict": "OK"}, "reason"),
    ("StateChanged", {"old": "Ready", "new": "Error", "reason": "x", "extra": 1}, "extra"),
    ("AcquisitionDone", {"job_id": "j", "part_id": "p", "recipe_id": "r", "bytes": "many"},
     "bytes"),
])
def test_a_wrong_payload_fails_at_the_publisher_naming_the_field(type_, data, text):
    bus = EventBus()
    with pytest.raises(ValueError, match=rf"event {type_}:(.|\n)*{text}"):
        bus.publish(type_, **data)
    with pytest.raises(ValueError, match=text):
        bus.allocate(type_, **data)
    assert bus.history() == []
    assert bus.publish("StationStopping").id == 1  # no id was spent on the failures
