"""``/docs`` and ``/redoc`` render on an isolated network: a real browser whose every
request to anything but 127.0.0.1 is refused (mock-tier station, real uvicorn)."""

from __future__ import annotations

import re
from urllib.parse import urlsplit

import httpx
import pytest

from tests.station.conftest import FakeScanner, mock_station
from tests.station.test_dashboard import ARGS, CHROMIUM, _Server

TITLE = "Light-field inspection station"


async def test_docs_assets_come_from_the_station(mock_settings):
    async with mock_station(mock_settings()) as c:
        for page in ("/docs", "/redoc"):
            html = (await c.get(page)).text
            links = re.findall(r'(?:src|href)="([^"]*)"', html)
            assert links and all(u.startswith("/docs-assets/") for u in links), links
        for asset in ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js"):
            r = await c.get(f"/docs-assets/{asset}")
            assert r.status_code == 200 and len(r.content) > 10_000, asset


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="Chromium not installed at /usr/bin/chromium")
def test_docs_and_redoc_render_without_network(mock_settings, tmp_path):
    from playwright.sync_api import sync_playwright

    from station.app import create_app

    app = create_app(mock_settings(), devices={"scanner": FakeScanner()})
    with _Server(app) as url, sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        refused: list[str] = []

        def only_local(route) -> None:
            if urlsplit(route.request.url).hostname == "127.0.0.1":
                route.continue_()
            else:
                refused.append(route.request.url)
                route.abort()

        try:
            ctx = b.new_context(viewport={"width": 1280, "height": 800})
            ctx.route("**/*", only_local)
            page = ctx.new_page()
            page.set_default_timeout(60_000)
            page.goto(f"{url}/docs")
            page.locator(".swagger-ui .info .title").filter(has_text=TITLE).wait_for()
            page.locator(".opblock-summary-path", has_text="/api/v1/jobs").first.wait_for()
            page.screenshot(path=tmp_path / "docs.png")
            page.goto(f"{url}/redoc")
            page.locator("h1", has_text=TITLE).wait_for()
            page.get_by_text("/api/v1/results/{job_id}").first.wait_for(state="attached")
            page.get_by_text("API docs by Redocly").wait_for()
            page.screenshot(path=tmp_path / "redoc.png")
        finally:
            b.close()
    # ReDoc's sidebar footer ("API docs by Redocly") always asks for its logo; offline the
    # image fails and ReDoc drops it (its onError), nothing else on the page depends on it
    cosmetic = {"https://cdn.redoc.ly/redoc/logo-mini.svg"}
    assert set(refused) <= cosmetic, f"the docs pages asked the network for {refused}"
    assert httpx.URL(url).host == "127.0.0.1"
