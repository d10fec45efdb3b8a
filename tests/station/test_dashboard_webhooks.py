"""The dashboard's Devices tab shows the webhook outbox: counts per endpoint and, for an
admin, the latest dead letters (real browser, mock-tier station, no network: the
webhook transport answers 410, a final error, so the delivery is dead at once)."""

from __future__ import annotations

import time

import httpx
import pytest

from tests.station.conftest import ADMIN, FakeScanner
from tests.station.test_dashboard import ARGS, CHROMIUM, _login, _Server

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Chromium not installed at /usr/bin/chromium"),
]


def test_devices_tab_shows_dead_webhook_deliveries(mock_settings, tmp_path):
    from playwright.sync_api import sync_playwright

    from station.app import create_app

    settings = mock_settings(webhooks=[{"url": "https://mes.example/hook",
                                        "secret": "0123456789abcdef",
                                        "events": ["ResultReady"], "max_attempts": 1}])
    app = create_app(settings, devices={"scanner": FakeScanner()},
                     http_transport=httpx.MockTransport(lambda r: httpx.Response(410)))
    with _Server(app) as url:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {ADMIN}"},
                          timeout=30) as c:
            assert c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"}).is_success
            job = c.post("/api/v1/jobs", json={"part_id": "wh-1", "recipe_id": "fake"}).json()
            for _ in range(300):
                if c.get("/api/v1/webhooks").json()["items"][0]["dead"] == 1:
                    break
                time.sleep(0.05)
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
            try:
                page = b.new_page()
                page.set_default_timeout(60_000)
                _login(page, url, ADMIN)
                box = page.get_by_test_id("webhooks")
                box.wait_for(state="visible")
                page.wait_for_function(
                    "document.querySelector('[data-testid=webhook-dead]')"
                    ".innerText.trim() === '1 dead'")
                text = box.inner_text()
                assert "https://mes.example/hook" in text and "0 pending" in text
                assert "Dead letters" in text and job["job_id"] in text and "HTTP 410" in text
                page.screenshot(path=tmp_path / "webhooks.png")
            finally:
                b.close()
