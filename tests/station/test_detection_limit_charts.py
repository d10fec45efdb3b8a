"""The detection-limit charts committed under docs/img (one per method family, issue 11)
are what the dashboard's Charts tab lists and serves."""

from __future__ import annotations

from pathlib import Path

from station.app import create_app
from tests.station.conftest import client_for

DOCS_IMG = Path(__file__).resolve().parents[2] / "docs" / "img"
CHARTS = ("detection_limit_scanner.png", "detection_limit_camera.png")


async def test_detection_limit_charts_are_served_by_the_charts_tab(mock_settings):
    async with client_for(create_app(mock_settings())) as client:
        items = (await client.get("/api/v1/dashboard/charts")).json()["items"]
        by_name = {c["name"]: c for c in items}
        for name in CHARTS:
            item = by_name[f"img/{name}"]
            assert item["title"] == "Detection limit " + name.split("_")[-1][:-4]
            served = await client.get(item["url"])
            assert served.status_code == 200
            assert served.headers["content-type"] == "image/png"
            assert served.content == (DOCS_IMG / name).read_bytes()
