"""The operator dashboard in a real browser: a real uvicorn server in simulator mode,
Debian's Chromium driven by Playwright.

One server (small recipe: 48 × 48 scan, 9 × 9 bins — the lens fit needs 40 split beams per
tangent, and a 32 × 32 scan has 26 — so a part takes well under a second) serves every test
of the module. The tests log in, prepare the recipe,
place an OK and a NOK part through the simulator panel, and check that the verdict,
the image, the defect table (against the REST result, number by number), the
outlines, the counters and the filmstrip follow; and that an operator's recipe
change is refused by the server with its 403 message on screen. Every state is
screenshotted under ``test-output/<test>/``.

Playwright's sync API runs in the (loop-free) test thread; the server runs its own
event loop in a second thread, so neither fights pytest-asyncio.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import httpx
import pytest

CHROMIUM = Path("/usr/bin/chromium")
REPO = Path(__file__).resolve().parents[2]
ADMIN = "admin-token-dashboard-test-0001"
LINE = "line-token-dashboard-test-0001"
OPERATOR = "operator-token-dashboard-test-1"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(),
                       reason="Chromium not installed at /usr/bin/chromium (apt-get install "
                              "chromium); the dashboard browser tests need it"),
]

# The station's model for a lens: the registered variation model (taught per-pixel k·σ
# over good parts). The part's own k·MAD is no model for a lens on a 5×5 detector: the
# bin-crossing grid scores ~6 where the flat zones between its lines score 0.006 ± 0.009
# (median, robust σ over the judged area), so median + 8·MAD = 0.08 lies far below the
# grid. It only passed while the rim-cut beams were judged: with them 54 % of the judged
# samples scored above 0.5, the median was 3.9 and the threshold 50; judged honestly
# (pipeline.part.beam_inside) the good lens came out as one 147 mm² "defect".
RECIPE = """\
method: cmd
description: tiny dashboard test recipe (48 x 48 scan)
acquisition: {spatial: [48, 48], field_mm: [28, 28], angular: [9, 9], max_angle_deg: 20,
              rays_per_beam: 4, beam_diameter_mm: 0.4}
threshold: {strategy: sigma, k: 8, per_pixel: true, dilate_px: 1}
teach: {parts: [lens-ok#1, lens-ok#2, lens-ok#3]}
tolerance: "1/1×0.25"
optics: {enabled: true, focal_tol_pct: 20}
"""
LENS = ("{kind: lens, diameter_mm: 25.4, center_thickness_mm: 5.24, front_radius_mm: 50.6, "
        "back_radius_mm: -50.6, ior: 1.51509}")
SCENES = {
    "lens-ok": f"name: lens-ok\ndescription: defect-free biconvex lens\nobject: {LENS}\n",
    "lens-bubble": (
        f"name: lens-bubble\ndescription: biconvex lens with an air bubble\nobject: {LENS}\n"
        "defects:\n  - {kind: bubble, name: bubble, center_mm: [-3.0, 2.5, 0.0], "
        "radius_mm: 1.2}\n"
    ),
}


class _Server:
    """uvicorn on 127.0.0.1, port 0, in a thread with its own event loop."""

    def __init__(self, app, port: int = 0) -> None:
        import uvicorn

        self.server = uvicorn.Server(uvicorn.Config(
            app, host="127.0.0.1", port=port, log_level="warning", lifespan="on",
            # An open event stream would hold a graceful shutdown for the whole timeout.
            timeout_graceful_shutdown=1))
        self.thread = threading.Thread(target=self.server.run, name="dashboard-uvicorn",
                                       daemon=True)

    def __enter__(self) -> str:
        self.thread.start()
        deadline = time.monotonic() + 120
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start within 120 s")
            time.sleep(0.05)
        port = self.server.servers[0].sockets[0].getsockname()[1]
        return f"http://127.0.0.1:{port}"

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(30)
        assert not self.thread.is_alive(), "uvicorn did not stop within 30 s"


def _settings(root: Path):
    from station.settings import Settings

    return Settings(
        mode="simulator", var_dir=root / "var", recipes_dir=root / "recipes",
        scenes_dir=root / "scenes", warm_kernels=False, admin_token=ADMIN,
        simulator={"scene": "lens-ok", "seed": 0, "devices": ["scanner", "psd"]},
        auth={"tokens": {LINE: "line", OPERATOR: "operator"}},
    )


@pytest.fixture(scope="module")
def station_app(tmp_path_factory):
    from station.app import create_app

    root = tmp_path_factory.mktemp("dashboard")
    (root / "recipes").mkdir()
    (root / "recipes" / "tiny-cmd.yaml").write_text(RECIPE)
    (root / "recipes" / "tiny-sigma.yaml").write_text(  # its good parts come from the wizard
        RECIPE.replace("tiny dashboard test recipe", "part type taught in the wizard")
        .replace("teach: {parts: [lens-ok#1, lens-ok#2, lens-ok#3]}\n", ""))
    (root / "scenes").mkdir()
    for name, text in SCENES.items():
        (root / "scenes" / f"{name}.yaml").write_text(text)
    return create_app(_settings(root))


@pytest.fixture(scope="module")
def station_url(station_app):
    with _Server(station_app) as url:
        yield url


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture
def page(browser, tmp_path):
    # A fresh context = a fresh profile (sessionStorage, cache) per test.
    ctx = browser.new_context(viewport={"width": 1920, "height": 1080})
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    # Generous: the first part of a session may wait for numba to load or compile its
    # kernels on a busy 2-core machine; a normal part takes well under a second.
    pg.set_default_timeout(60_000)
    yield pg
    ctx.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def _api(url: str, token: str) -> httpx.Client:
    return httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=20)


def _login(page, url: str, token: str) -> None:
    page.goto(url + "/")
    page.get_by_test_id("login").wait_for(state="visible")
    page.get_by_test_id("login-token").fill(token)
    page.get_by_test_id("login-submit").click()
    page.get_by_test_id("login").wait_for(state="hidden")
    page.locator("body[data-ready]").wait_for(state="attached")


def _text(page, testid: str) -> str:
    return page.get_by_test_id(testid).inner_text().strip()


def _wait_text(page, testid: str, want: str, timeout_s: float = 60) -> None:
    page.wait_for_function(
        "([id, want]) => { const e = document.querySelector(`[data-testid=\"${id}\"]`);"
        " return e && e.innerText.trim() === want; }", arg=[testid, want],
        timeout=timeout_s * 1000)


def _tab(page, name: str) -> None:
    page.locator(f'.tab[data-tab="{name}"]').click()


def _inspect_scene(page, scene: str, shift_x: float = 0.0) -> None:
    """Place ``scene`` with the simulator panel (inline, pose overridden) and inspect it."""
    _tab(page, "sim")
    page.get_by_test_id("sim-scene").select_option(scene)
    page.locator("#sim-sx").fill(str(shift_x))
    page.get_by_test_id("sim-place-run").click()


def test_login_prepare_ok_then_nok(page, station_url, test_output_dir):
    shots = test_output_dir
    page.goto(station_url + "/")
    page.get_by_test_id("login").wait_for(state="visible")
    page.get_by_test_id("login-token").fill("not-a-token")
    page.get_by_test_id("login-submit").click()
    page.wait_for_function("document.querySelector('[data-testid=login-msg]').innerText"
                           ".includes('unknown or revoked token')")
    page.screenshot(path=shots / "01-login-refused.png")
    page.get_by_test_id("login-token").fill(LINE)
    page.get_by_test_id("login-submit").click()
    page.get_by_test_id("login").wait_for(state="hidden")
    assert _text(page, "role") == "LINE"
    # No recipe prepared yet: OPC 40100 Initialized, and the job button is disabled and
    # says why; the recipe made for the part on the bench is selected and the banner
    # offers to teach it.
    _wait_text(page, "state", "Initialized")
    assert page.get_by_test_id("start-single").is_disabled()
    # (the recipe list arrives in its own request, after or before the state)
    page.wait_for_function("document.querySelector('[data-testid=recipe-select]').value"
                           " === 'tiny-cmd'", timeout=20_000)
    title = page.get_by_test_id("start-single").get_attribute("title")
    assert title.startswith("Disabled: ") and "not prepared" in title and "tiny-cmd" in title
    assert "nothing to reset" in page.get_by_test_id("reset").get_attribute("title")
    page.get_by_test_id("next-step").wait_for(state="visible")
    assert "fits the part on the bench (lens-ok)" in _text(page, "next-step")
    assert page.get_by_test_id("next-prepare").is_enabled()
    page.screenshot(path=shots / "02-initialized.png")

    # Teach wizard: prepare the recipe; the state follows to Ready over SSE.
    _tab(page, "teach")
    assert page.get_by_test_id("lfg-calibration").is_hidden()  # no camera + generator here
    page.get_by_test_id("prepare").click()
    _wait_text(page, "state", "Ready")
    page.wait_for_function("document.getElementById('recipe-prep').innerText === 'prepared'")
    assert "Prepared" in _text(page, "prepare-text")
    page.get_by_test_id("next-step").wait_for(state="hidden")
    assert page.get_by_test_id("start-single").get_attribute("title") == ""
    page.screenshot(path=shots / "03-prepared.png")

    # --- an OK part
    _inspect_scene(page, "lens-ok")
    page.wait_for_function("document.getElementById('verdict-word').innerText === 'OK'")
    page.wait_for_function("document.getElementById('img').naturalWidth > 0")
    _wait_text(page, "count-parts", "1")
    assert _text(page, "count-ok") == "1" and _text(page, "count-nok") == "0"
    assert _text(page, "count-yield") == "100.0%"
    assert _text(page, "defect-count") == "0"
    assert page.locator("#defect-table tbody tr").count() == 0
    assert "verdict v-OK" in page.get_by_test_id("verdict").get_attribute("class")
    page.wait_for_function("document.querySelectorAll('#filmstrip .thumb').length === 1")
    page.screenshot(path=shots / "04-ok.png")

    # --- a NOK part, shifted 2 mm in x by the simulator panel's pose override
    _inspect_scene(page, "lens-bubble", shift_x=2.0)
    page.wait_for_function("document.getElementById('verdict-word').innerText === 'NOK'")
    _wait_text(page, "count-parts", "2")
    assert _text(page, "count-ok") == "1" and _text(page, "count-nok") == "1"
    assert _text(page, "count-yield") == "50.0%"
    assert _text(page, "count-errors") == "0"
    page.wait_for_function("document.querySelectorAll('#overlay rect.d').length > 0")
    page.screenshot(path=shots / "05-nok.png")

    # The screen shows the station's result: same reason, same defects, same numbers.
    with _api(station_url, LINE) as api:
        latest = api.get("/api/v1/results", params={"limit": 1}).json()["items"][0]
        placed = api.get("/api/v1/sim/part").json()
    content = latest["content"]
    assert latest["part_id"] == _text(page, "current-part")
    assert placed["name"] == "lens-bubble"
    assert content["verdict"] == "NOK"
    assert _text(page, "verdict-reason") == content["reason"]
    rows = page.locator("#defect-table tbody tr")
    assert rows.count() == len(content["defects"]) == int(_text(page, "defect-count"))
    assert page.locator("#overlay rect.d").count() == len(content["defects"])
    for i, d in enumerate(content["defects"]):
        cells = rows.nth(i).locator("td").all_inner_texts()
        assert cells[0] == str(i + 1)                 # numbered 1, 2, … as in the reason
        assert float(cells[2]) == pytest.approx(d["center_mm"][0], abs=0.006)
        assert float(cells[3]) == pytest.approx(d["center_mm"][1], abs=0.006)
        assert float(cells[4]) == pytest.approx(d["area_mm2"], abs=6e-4)
        assert float(cells[5]) == pytest.approx(d["grade_mm"], abs=6e-4)
        # issue 24: each defect's class beside its number, its colour on the outline
        assert cells[1].split()[-1] == d["class"]
        assert rows.nth(i).locator("td.cls").get_attribute("data-class") == d["class"]
        assert page.locator(f'#overlay rect.d[data-i="{i}"]').get_attribute(
            "data-class") == d["class"]
    assert page.locator("#defect-table thead th").nth(1).inner_text() == "class"
    legend = page.get_by_test_id("class-legend")
    assert legend.is_visible()
    classes = [d["class"] for d in content["defects"]]
    for cls in set(classes):
        assert legend.locator(f'[data-class="{cls}"]').inner_text().endswith(
            f"{cls} {classes.count(cls)}")
    # The lens panel: the part's optics figures as REST has them, the tolerance verdict,
    # and the power map opening as an image.
    o = content["optics"]
    assert o and page.get_by_test_id("optics").is_visible()
    table = page.get_by_test_id("optics-table")
    focal = table.locator('[data-key="focal_mm"] .v').inner_text()
    assert float(focal.split()[0]) == pytest.approx(o["focal_mm"], abs=6e-4)
    power = table.locator('[data-key="power_dpt"] .v').inner_text()
    assert float(power.split()[0]) == pytest.approx(o["power_dpt"], abs=6e-4)
    for key in ("power_error_pct", "decenter_mm", "tilt_deg", "residual_rms_mrad"):
        assert table.locator(f'[data-key="{key}"]').count() == 1, key
    error = table.locator('[data-key="power_error_pct"] .v').inner_text()
    assert "±20" in error and float(error.split()[0]) == pytest.approx(o["power_error_pct"],
                                                                        abs=0.006)
    assert _text(page, "optics-verdict") == ("in tolerance" if o["ok"] else "out of tolerance")
    page.screenshot(path=shots / "05b-nok-classes-optics.png")
    page.get_by_test_id("power-map").click()
    page.wait_for_function("document.getElementById('power-img').naturalWidth > 0")
    assert page.get_by_test_id("power-map-modal").is_visible()
    size = page.evaluate("[document.getElementById('power-img').naturalWidth,"
                         " document.getElementById('power-img').naturalHeight]")
    assert size[0] > size[1] >= 256  # the power and residual panels side by side
    page.screenshot(path=shots / "05c-power-map.png")
    page.get_by_test_id("power-map-close").click()
    assert page.get_by_test_id("power-map-modal").is_hidden()

    # The bubble sits at x = -3 mm in the part; the 2 mm shift moves it to about -1 mm.
    xs = [d["center_mm"][0] for d in content["defects"]]
    assert min(abs(x - (-1.0)) for x in xs) < 1.0, xs

    # Outline geometry: the SVG box of defect 0 is its bbox (in score pixels), flipped
    # because the image is drawn y up; one number per outline, 1-based.
    top, left, bottom, right = content["defects"][0]["bbox_px"]
    h, w = content["image_shape"]
    box = page.locator('#overlay rect.d[data-i="0"]')
    assert float(box.get_attribute("x")) == pytest.approx(left - 0.6)
    assert float(box.get_attribute("width")) == pytest.approx(right - left + 1.2)
    assert float(box.get_attribute("y")) == pytest.approx(h - 1 - bottom - 0.6)
    assert float(box.get_attribute("height")) == pytest.approx(bottom - top + 1.2)
    assert page.locator("#overlay").get_attribute("viewBox") == f"0 0 {w} {h}"
    assert page.locator('#overlay text[data-i="0"]').text_content() == "1"
    assert page.locator("#overlay text[data-i]").count() == len(content["defects"])
    # One fixed scale: score ÷ threshold, the threshold on the legend, mm axes, a scale bar.
    assert content["image_scale"] == {"kind": "score/threshold", "max": 2.0, "y": "up"}
    assert "threshold" in _text(page, "legend-threshold")
    assert page.get_by_test_id("legend-threshold").is_visible()
    assert page.locator("#overlay .axes text.ax").count() >= 4
    assert page.get_by_test_id("scalebar").is_visible()
    assert _text(page, "scalebar").endswith(" mm")

    # Table ↔ outline: hovering a row highlights its outline; a click zooms onto it.
    rows.nth(0).hover()
    assert "sel" in box.get_attribute("class")
    assert "sel" in rows.nth(0).get_attribute("class")
    assert page.locator("#zoom-level").inner_text() == "100%"
    rows.nth(0).click()
    zoom = int(page.locator("#zoom-level").inner_text().rstrip("%"))
    assert zoom >= 200
    page.screenshot(path=shots / "06-nok-defect-zoomed.png")
    page.locator("#zoom-fit").click()
    assert page.locator("#zoom-level").inner_text() == "100%"
    # And hovering an outline highlights its row.
    page.mouse.move(0, 0)
    box.hover(force=True)
    assert "sel" in rows.nth(0).get_attribute("class")

    # Cycle-time trend: one point per completed part, min/mean/max filled.
    page.wait_for_function("document.querySelectorAll('#ct-chart circle').length === 2")
    assert page.locator("#ct-mean").inner_text() != "—"

    # Filmstrip: two results, newest first; filter to OK and browse back to it.
    thumbs = page.locator("#filmstrip .thumb")
    page.wait_for_function("document.querySelectorAll('#filmstrip .thumb').length === 2")
    assert thumbs.nth(0).get_attribute("class").split()[:2] == ["thumb", "NOK"]
    page.get_by_test_id("filter-verdict").select_option("OK")
    page.wait_for_function("document.querySelectorAll('#filmstrip .thumb').length === 1")
    thumbs.nth(0).click()
    page.wait_for_function("document.getElementById('verdict-word').innerText === 'OK'")
    assert page.locator("#live").is_visible()
    page.screenshot(path=shots / "07-filmstrip-filtered-ok.png")
    page.locator("#live").click()
    page.wait_for_function("document.getElementById('verdict-word').innerText === 'NOK'")

    # Devices and event log.
    _tab(page, "devices")
    scanner = page.locator('#devices li[data-kind="scanner"]')
    assert "connected" in scanner.get_attribute("class")
    assert "absent" in page.locator('#devices li[data-kind="camera"]').get_attribute("class")
    page.screenshot(path=shots / "08-devices.png")
    _tab(page, "events")
    log = page.get_by_test_id("event-log").inner_text()
    assert "ResultReady" in log and "StateChanged" in log and "RecipePrepared" in log
    page.screenshot(path=shots / "09-events.png")


# Every control the page shows, checked for being on screen and not clipped: not outside
# the viewport, not cut by an ancestor that clips (a scroll container may hide it only in
# the direction it scrolls), and its own text not wider than its box. The side panel's
# tab bodies, the filmstrip and the tables scroll by design; the two columns must not.
_CLIPPED = """() => {
  const W = innerWidth, H = innerHeight, bad = [];
  const name = (el) => el.dataset.testid || el.id || el.className || el.tagName;
  const sel = "button, select, input, textarea, .state, .chip, .tile, .tab, .legend, " +
              "#verdict-reason, #verdict-word, .conn, .scalebar";
  for (const el of document.querySelectorAll(sel)) {
    if (!el.getClientRects().length || getComputedStyle(el).visibility === "hidden") continue;
    if (el.closest(".modal, [hidden]")) continue;
    const r = el.getBoundingClientRect();
    if (r.width < 1 || r.height < 1) continue;
    let scrollsX = false, scrollsY = false;
    for (let a = el.parentElement; a && a !== document.body; a = a.parentElement) {
      const cs = getComputedStyle(a), ar = a.getBoundingClientRect();
      const sx = /auto|scroll/.test(cs.overflowX), sy = /auto|scroll/.test(cs.overflowY);
      if (cs.overflowX !== "visible" && !sx && (r.left < ar.left - 1 || r.right > ar.right + 1))
        bad.push(`${name(el)}: clipped (x) by ${name(a)}`);
      if (cs.overflowY !== "visible" && !sy && (r.top < ar.top - 1 || r.bottom > ar.bottom + 1))
        bad.push(`${name(el)}: clipped (y) by ${name(a)}`);
      scrollsX = scrollsX || sx; scrollsY = scrollsY || sy;
    }
    if (!scrollsX && (r.left < -1 || r.right > W + 1)) bad.push(`${name(el)}: off-screen (x)`);
    if (!scrollsY && (r.top < -1 || r.bottom > H + 1)) bad.push(`${name(el)}: off-screen (y)`);
    if (el.matches("button, .chip, .state, .tab") && el.scrollWidth > el.clientWidth + 1)
      bad.push(`${name(el)}: text wider than its box`);
  }
  for (const c of document.querySelectorAll(".col-main, .col-side, html"))
    if (c.scrollHeight > c.clientHeight + 1 || c.scrollWidth > c.clientWidth + 1)
      bad.push(`${name(c)} scrolls (${c.scrollWidth}×${c.scrollHeight} in ` +
               `${c.clientWidth}×${c.clientHeight})`);
  return bad;
}"""

PANELS = [(1024, 768), (1280, 800), (1920, 1080)]


@pytest.mark.parametrize("size", PANELS, ids=[f"{w}x{h}" for w, h in PANELS])
def test_panel_sizes_nothing_clipped(browser, station_url, test_output_dir, size):
    """The operator screen on common panels: every control on screen and whole, the NOK
    reason on readable lines, the side panel opened wide for the teach wizard and editor."""
    w, h = size
    ctx = browser.new_context(viewport={"width": w, "height": h})
    pg = ctx.new_page()
    pg.set_default_timeout(60_000)
    try:
        _login(pg, station_url, ADMIN)   # admin: every tab and button shows
        # The newest result (the first test's NOK part) comes on screen with its image.
        pg.wait_for_function("['OK', 'NOK'].includes(document.getElementById('verdict-word')"
                             ".innerText)")
        pg.wait_for_function("document.getElementById('img').naturalWidth > 0")
        pg.screenshot(path=test_output_dir / f"{w}x{h}-main.png")
        assert pg.evaluate(_CLIPPED) == []
        reason = pg.get_by_test_id("verdict-reason").bounding_box()
        assert reason["width"] >= 240          # 1024 × 768 wrapped it one character a line
        assert pg.get_by_test_id("image-stage").bounding_box()["height"] >= 220
        for tab in ("devices", "events", "teach", "recipe", "sim", "bench", "tokens"):
            _tab(pg, tab)
            assert pg.evaluate(_CLIPPED) == [], tab
        # The side panel opened wide: the teach wizard and the recipe editor get room.
        pg.get_by_test_id("tabs-expand").click()
        _tab(pg, "teach")
        panel = pg.locator(".tabs-panel").bounding_box()
        assert panel["width"] >= min(980, w - 24) - 2 and panel["height"] >= h - 160
        assert panel["x"] >= 0 and panel["x"] + panel["width"] <= w + 1
        assert pg.evaluate(_CLIPPED) == []
        pg.screenshot(path=test_output_dir / f"{w}x{h}-teach-wide.png")
        _tab(pg, "recipe")
        assert pg.get_by_test_id("recipe-json").bounding_box()["height"] >= 200
        pg.get_by_test_id("tabs-expand").click()
        assert pg.locator(".tabs-panel").bounding_box()["width"] < 500
    finally:
        ctx.close()


def test_tokens_tab_issues_and_revokes(page, station_url, test_output_dir):
    """An admin issues a token on the Tokens tab (its secret shown once), sees it listed by
    label, and revokes it: the station refuses it from then on."""
    _login(page, station_url, ADMIN)
    _tab(page, "tokens")
    page.get_by_test_id("token-role").select_option("operator")
    page.get_by_test_id("token-label").fill("panel line 3")
    page.get_by_test_id("token-create").click()
    page.get_by_test_id("token-new").wait_for(state="visible")
    secret = _text(page, "token-secret")
    with _api(station_url, secret) as api:
        assert api.get("/api/v1/dashboard/whoami").json()["role"] == "operator"
    row = page.locator("#tokens-table tbody tr", has_text="panel line 3")
    row.wait_for(state="visible")
    assert row.locator("td").nth(1).inner_text() == "operator"
    page.screenshot(path=test_output_dir / "01-token-issued.png")
    row.get_by_role("button", name="Revoke").click()
    row.wait_for(state="detached")
    with _api(station_url, secret) as api:
        assert api.get("/api/v1/dashboard/whoami").status_code == 401


def test_operator_screen_roles_and_tokens_tab(page, station_url):
    # An operator sees no Tokens tab; Stop and Halt need the line role by default.
    _login(page, station_url, OPERATOR)
    assert page.locator("#tab-tokens").is_hidden()
    for testid in ("stop", "halt"):
        b = page.get_by_test_id(testid)
        assert b.get_attribute("data-needs") == "line" and "locked" in b.get_attribute("class")


def test_operator_may_halt_where_the_setting_allows(page, tmp_path):
    """``auth.operator_can_stop``: an operator's Stop and Halt are not locked, and Halt
    halts the station."""
    from station.app import create_app

    (tmp_path / "recipes").mkdir()
    (tmp_path / "recipes" / "tiny-cmd.yaml").write_text(RECIPE)
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "lens-ok.yaml").write_text(SCENES["lens-ok"])
    base = _settings(tmp_path)
    settings = base.model_copy(update={"auth": base.auth.model_copy(
        update={"operator_can_stop": True})})
    with _Server(create_app(settings)) as url:
        _login(page, url, OPERATOR)
        _wait_text(page, "state", "Initialized")
        for testid in ("stop", "halt"):
            b = page.get_by_test_id(testid)
            assert b.get_attribute("data-needs") == "operator"
            assert "locked" not in b.get_attribute("class")
        assert "locked" in page.get_by_test_id("reset").get_attribute("class")
        page.get_by_test_id("halt").click()
        _wait_text(page, "state", "Halted")
        page.goto("about:blank")


def test_operator_cannot_change_recipe(page, station_url, test_output_dir):
    with _api(station_url, ADMIN) as api:
        before = api.get("/api/v1/recipes/tiny-cmd").json()
    _login(page, station_url, OPERATOR)
    assert _text(page, "role") == "OPERATOR"
    # Buttons beyond the role are marked; the server is what refuses.
    assert "locked" in page.get_by_test_id("recipe-save").get_attribute("class")
    assert "locked" in page.get_by_test_id("start-single").get_attribute("class")
    _tab(page, "recipe")
    page.wait_for_function("document.getElementById('recipe-json').value.includes('tiny-cmd')")
    body = json.loads(page.get_by_test_id("recipe-json").input_value())
    body["threshold"]["k"] = 3.0
    page.get_by_test_id("recipe-json").fill(json.dumps(body, indent=2, ensure_ascii=False))
    page.get_by_test_id("recipe-save").click()
    page.wait_for_function("document.getElementById('recipe-msg').innerText.includes('403')")
    msg = _text(page, "recipe-msg")
    assert "role 'operator' may not do this; it needs 'admin'" in msg
    assert "err" in page.get_by_test_id("recipe-msg").get_attribute("class")
    page.screenshot(path=test_output_dir / "01-operator-recipe-refused.png")
    with _api(station_url, ADMIN) as api:
        after = api.get("/api/v1/recipes/tiny-cmd").json()
    assert after["version"] == before["version"]
    assert after["threshold"] == before["threshold"]
    # What an operator may do: acknowledge the NOK part on screen (recorded with who).
    assert _text(page, "verdict").startswith("NOK")
    page.locator("#ack").click()
    page.wait_for_function("document.getElementById('ack-info').innerText.includes('operator:')")
    assert page.locator("#ack").is_hidden()
    with _api(station_url, OPERATOR) as api:
        shown = api.get("/api/v1/results", params={"limit": 1}).json()["items"][0]
    assert shown["acknowledged_by"].startswith("operator:") and shown["acknowledged_at"]


def test_teach_wizard_n_good_parts(page, station_url, test_output_dir):
    """An engineer teaches a part type: taught k·σ statistics from N good parts."""
    _login(page, station_url, ADMIN)
    page.get_by_test_id("recipe-select").select_option("tiny-sigma")
    _tab(page, "teach")
    page.wait_for_function("document.getElementById('teach-recipe').innerText.includes('tiny-sigma')")
    page.locator("#teach-ref").select_option("lens-ok")
    page.locator("#teach-n").fill("3")
    page.locator("#teach-strategy").select_option("sigma")
    page.locator("#teach-k").fill("6")
    page.locator("#teach-save").click()
    page.wait_for_function("document.getElementById('teach-save-msg').innerText === 'Saved as v2'")
    page.wait_for_function("document.getElementById('recipe-prep').innerText === 'not prepared'")
    page.screenshot(path=test_output_dir / "01-teach-settings-saved.png")
    page.get_by_test_id("prepare").click()
    page.wait_for_function(
        "document.querySelector('[data-testid=prepare-text]').innerText.startsWith('Prepared')")
    assert "done" in page.locator("#step-3").get_attribute("class")
    assert "active" in page.locator("#step-4").get_attribute("class")
    page.screenshot(path=test_output_dir / "02-teach-prepared.png")
    with _api(station_url, ADMIN) as api:
        recipe = api.get("/api/v1/recipes/tiny-sigma").json()
        events = api.get("/api/v1/events/recent").json()["items"]
    assert recipe["version"] == 2 and recipe["is_prepared"]
    # Statistics from three parts of the reference's lot, not three scans of one part.
    assert recipe["teach"] == {"reference": "lens-ok", "n_parts": 3,
                               "parts": ["lens-ok#1", "lens-ok#2", "lens-ok#3"]}
    assert recipe["threshold"]["strategy"] == "sigma" and recipe["threshold"]["k"] == 6
    assert recipe["threshold"]["per_pixel"] is True
    steps = [e["data"]["text"] for e in events if e["type"] == "RecipePrepareProgress"
             and e["data"]["recipe_id"] == "tiny-sigma"]
    assert steps[-2:] == ["good part 3 of 3", "statistics done"]
    _tab(page, "events")
    assert "tiny-sigma: good part 3 of 3 (2/3)" in page.get_by_test_id("event-log").inner_text()
    # Step 4: inspect a test part with the taught recipe.
    _tab(page, "teach")
    page.locator("#teach-verify").click()
    page.wait_for_function("document.getElementById('verdict-meta').innerText"
                           ".includes('tiny-sigma v2')")
    page.screenshot(path=test_output_dir / "03-teach-verified.png")
    assert _text(page, "verdict").split()[0] in ("OK", "NOK")
    # A registered recipe's result shows where the part lay against the taught reference.
    assert _text(page, "verdict-pose").startswith("pose: shift (")


def test_benchmark_chart_panel(page, station_url, test_output_dir, tmp_path, monkeypatch):
    """A chart the evaluation wrote is served and shown; without charts the tab is hidden."""
    import cv2
    import numpy as np

    from station.api.routes import dashboard

    empty, out = tmp_path / "empty", tmp_path / "bench-out"
    empty.mkdir()
    out.mkdir()
    monkeypatch.setattr(dashboard, "CHART_DIRS", (empty,))
    with _api(station_url, OPERATOR) as api:
        assert api.get("/api/v1/dashboard/charts").json() == {"items": []}
    _login(page, station_url, OPERATOR)
    assert page.locator("#tab-bench").is_hidden()

    rng = np.random.default_rng(0)
    png = (rng.random((60, 90, 3)) * 255).astype(np.uint8)
    assert cv2.imwrite(str(out / "accuracy_vs_speed.png"), png)
    monkeypatch.setattr(dashboard, "CHART_DIRS", (out,))
    with _api(station_url, OPERATOR) as api:
        items = api.get("/api/v1/dashboard/charts").json()["items"]
        assert [c["name"] for c in items] == ["accuracy_vs_speed.png"]
        served = api.get(items[0]["url"])
        assert served.status_code == 200 and served.content == (out / "accuracy_vs_speed.png"
                                                                ).read_bytes()
    page.reload()
    page.get_by_test_id("login").wait_for(state="hidden")  # token kept in sessionStorage
    page.locator("#tab-bench").wait_for(state="visible")
    _tab(page, "bench")
    page.wait_for_function("document.querySelector('#charts img') &&"
                           " document.querySelector('#charts img').naturalWidth === 90")
    assert "Accuracy vs speed" in page.get_by_test_id("bench-charts").inner_text()
    page.screenshot(path=test_output_dir / "01-benchmark-chart.png")
    page.locator("#charts figure").first.click()
    page.get_by_test_id("lightbox").wait_for(state="visible")
    page.keyboard.press("Escape")
    page.get_by_test_id("lightbox").wait_for(state="hidden")


def test_static_files_and_views(station_url):
    """The page is public and self-contained; data views need a token."""
    with httpx.Client(base_url=station_url, timeout=10) as anon:
        page = anon.get("/")
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        # Nothing is fetched from outside the station.
        for asset in ("/static/index.html", "/static/app.js", "/static/app.css",
                      "/static/chart.js"):
            text = anon.get(asset).text
            assert "http://" not in text.replace("http://www.w3.org/2000/svg", "")
            assert "https://" not in text
        assert anon.get("/static/app.js").headers["content-type"].startswith("text/javascript")
        assert anon.get("/static/../app.py").status_code == 404
        assert anon.get("/static/%2e%2e/app.py").status_code == 404
        assert anon.get("/api/v1/dashboard/stats").status_code == 401
    with _api(station_url, OPERATOR) as api:
        me = api.get("/api/v1/dashboard/whoami").json()
        assert me == {"role": "operator", "who": me["who"], "mode": "simulator",
                      "stop_role": "line"}
        scenes = api.get("/api/v1/dashboard/scenes").json()["items"]
        assert [s["name"] for s in scenes] == ["lens-bubble", "lens-ok"]
        assert scenes[0]["defects"] == 1 and scenes[0]["scene"]["object"]["kind"] == "lens"
        devices = {d["kind"]: d for d in api.get("/api/v1/dashboard/devices").json()["items"]}
        assert devices["scanner"]["status"] == "connected"
        assert devices["scanner"]["info"]["angular"] == [9, 9]
        assert devices["lfg"]["status"] == "absent"
        assert api.get("/api/v1/dashboard/charts/none.png").status_code == 404
        assert api.get("/api/v1/dashboard/charts/../pyproject.toml").status_code == 404


def test_external_trigger_fault_reset_halt(page, station_app, station_url, test_output_dir):
    """A PLC triggers parts over REST: the page follows live; a scanner fault shows Error,
    the condition and the failed job; acknowledge & reset and halt work from the page."""
    _login(page, station_url, LINE)
    _wait_text(page, "state", "Ready")
    page.wait_for_function("document.getElementById('c-parts').innerText !== '0'")
    parts, errors = int(_text(page, "count-parts")), int(_text(page, "count-errors"))
    with _api(station_url, LINE) as api:
        assert api.put("/api/v1/sim/part", json={"scene": "lens-ok"}).status_code == 200
        assert api.post("/api/v1/jobs", json={"part_id": "PLC-0001",
                                              "recipe_id": "tiny-cmd"}).status_code == 202
    _wait_text(page, "current-part", "PLC-0001")
    page.wait_for_function("document.getElementById('verdict-meta').innerText"
                           ".startsWith('PLC-0001')")
    _wait_text(page, "count-parts", str(parts + 1))

    # The laser reports a fault mid-scan: the job fails, the station enters Error.
    station_app.state.station.bench.inject_fault("scanner", "error", line=5)
    with _api(station_url, LINE) as api:
        assert api.post("/api/v1/jobs", json={"part_id": "PLC-0002",
                                              "recipe_id": "tiny-cmd"}).status_code == 202
    _wait_text(page, "state", "Error")
    assert "st-Error" in page.get_by_test_id("state").get_attribute("class")
    page.get_by_test_id("conditions").wait_for(state="visible")
    assert "scanner" in _text(page, "conditions")
    page.wait_for_function("document.getElementById('verdict-word').innerText === 'FAILED'")
    assert "acquisition failed" in _text(page, "verdict-reason")
    _wait_text(page, "count-errors", str(errors + 1))
    _tab(page, "devices")
    page.wait_for_function(
        "document.querySelector('#devices li[data-kind=scanner]').classList.contains('fault')")
    assert page.get_by_test_id("start-single").is_disabled()
    page.screenshot(path=test_output_dir / "01-scanner-fault.png")

    page.locator("#cond-reset").click()
    _wait_text(page, "state", "Ready")
    page.get_by_test_id("conditions").wait_for(state="hidden")
    page.wait_for_function(
        "document.querySelector('#devices li[data-kind=scanner]').classList.contains('connected')")
    page.screenshot(path=test_output_dir / "02-reset.png")

    page.get_by_test_id("halt").click()
    _wait_text(page, "state", "Halted")
    page.get_by_test_id("conditions").wait_for(state="visible")
    page.screenshot(path=test_output_dir / "03-halted.png")
    page.get_by_test_id("reset").click()
    _wait_text(page, "state", "Ready")


def test_continuous_stop_and_part_id_entry(page, station_url, test_output_dir):
    """Continuous mode from the page, stopped from the page; a typed part id + Enter
    inspects that part; the part-id filter finds it again."""
    with _api(station_url, LINE) as api:  # self-contained when run alone
        assert api.post("/api/v1/recipes/tiny-cmd/prepare",
                        params={"wait": "true"}).status_code == 200
        assert api.put("/api/v1/sim/part", json={"scene": "lens-ok"}).status_code == 200
    _login(page, station_url, LINE)
    _wait_text(page, "state", "Ready")
    page.get_by_test_id("part-id").fill("SN-4711")
    page.get_by_test_id("part-id").press("Enter")
    _wait_text(page, "current-part", "SN-4711")
    page.wait_for_function("document.getElementById('verdict-meta').innerText"
                           ".startsWith('SN-4711')")
    page.wait_for_function("document.getElementById('c-parts').innerText !== '0'")
    parts = int(_text(page, "count-parts"))

    page.get_by_test_id("part-id").fill("")
    page.get_by_test_id("start-continuous").click()
    _wait_text(page, "state", "ContinuousExecution")
    page.wait_for_function(f"+document.getElementById('c-parts').innerText >= {parts + 3}")
    page.screenshot(path=test_output_dir / "01-continuous.png")
    page.get_by_test_id("stop").click()
    _wait_text(page, "state", "Ready")
    page.wait_for_function("document.getElementById('verdict-meta').innerText"
                           ".startsWith('cont-')")
    with _api(station_url, LINE) as api:
        done = api.get("/api/v1/results", params={"limit": 500}).json()["items"]
    assert sum(r["part_id"].startswith("cont-") for r in done) >= 3
    # The last result to finish is on screen once the stream has calmed down. (Last
    # *finished*, not last created: a submission cut off by the stop ends Aborted at
    # once, before the job still in the machine completes.)
    newest = max((r for r in done if r["result_state"] != "Processing"),
                 key=lambda r: r["finished_at"])
    page.wait_for_function(
        "([part]) => document.getElementById('verdict-meta').innerText.startsWith(part)",
        arg=[newest["part_id"]])

    page.get_by_test_id("filter-part").fill("SN-4711")
    page.wait_for_function("document.querySelectorAll('#filmstrip .thumb').length === 1")
    assert "SN-4711" in page.locator("#filmstrip .thumb").inner_text()


def test_page_follows_a_restarted_daemon(page, station_app, station_url, test_output_dir):
    """The daemon restarts (event ids begin again at 1): the page reconnects by itself and
    keeps showing new results, without a reload."""
    import socket

    from station.app import create_app

    root = Path(station_app.state.settings.var_dir).parent
    with socket.socket() as s:  # a fixed port, so the page finds the new process again
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with _Server(create_app(_settings(root)), port=port) as url:
        with _api(url, LINE) as api:
            api.post("/api/v1/recipes/tiny-cmd/prepare", params={"wait": "true"})
            for _ in range(30):  # the old process left many events: let ids grow past 1
                api.put("/api/v1/sim/part", json={"scene": "lens-ok"})
        _login(page, url, LINE)
        page.wait_for_function("document.getElementById('conn').innerText.includes('live')")
    page.wait_for_function("document.getElementById('conn').innerText.includes('offline')")
    with _Server(create_app(_settings(root)), port=port) as url:
        page.wait_for_function("document.getElementById('conn').innerText.includes('live')")
        with _api(url, LINE) as api:
            assert api.post("/api/v1/jobs", json={"part_id": "AFTER-RESTART",
                                                  "recipe_id": "tiny-cmd"}).status_code == 202
        page.wait_for_function("document.getElementById('verdict-meta').innerText"
                               ".startsWith('AFTER-RESTART')")
        page.screenshot(path=test_output_dir / "01-after-restart.png")
        page.goto("about:blank")  # close the stream before this server stops


def test_lfg_calibration_card(page, tmp_path, test_output_dir):
    """With a camera and a light-field generator the teach tab calibrates the generator."""
    from station.app import create_app

    (tmp_path / "recipes").mkdir()
    # The card is for recipes that drive the generator: not for a fusion recipe (camera
    # and light controller only), shown for the inverse light field.
    for rid in ("lens-fusion-noise", "lens-inverse-lf"):
        (tmp_path / "recipes" / f"{rid}.yaml").write_text(
            (REPO / "config" / "recipes" / f"{rid}.yaml").read_text())
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "lens-ok.yaml").write_text(SCENES["lens-ok"])
    settings = _settings(tmp_path).model_copy(update={"simulator": _settings(
        tmp_path).simulator.model_copy(update={"devices": ("scanner", "psd", "camera", "lfg")})})
    with _Server(create_app(settings)) as url:
        _login(page, url, ADMIN)
        # The camera's info leaves out what is empty (it printed "missing_features=").
        with _api(url, ADMIN) as api:
            cam = next(d for d in api.get("/api/v1/dashboard/devices").json()["items"]
                       if d["kind"] == "camera")
        assert cam["info"]["missing_features"] == []
        camera = page.locator('#devices li[data-kind="camera"] .info')
        camera.wait_for(state="visible")
        assert "width=" in camera.inner_text() and "missing_features" not in camera.inner_text()
        _tab(page, "teach")
        page.get_by_test_id("recipe-select").select_option("lens-fusion-noise")
        page.wait_for_function("document.getElementById('teach-recipe').innerText"
                               ".includes('lens-fusion-noise')")
        assert page.get_by_test_id("lfg-calibration").is_hidden()
        page.get_by_test_id("recipe-select").select_option("lens-inverse-lf")
        page.get_by_test_id("lfg-calibration").wait_for(state="visible")
        # the card shows before its summary is fetched: wait for the text, not the card
        _wait_text(page, "lfg-cal-summary", "Not calibrated yet.")
        assert _text(page, "lfg-cal-summary") == "Not calibrated yet."
        page.get_by_test_id("lfg-calibrate").click()
        page.wait_for_function("document.querySelector('[data-testid=lfg-cal-summary]')"
                               ".innerText.startsWith('Calibrated')")
        with _api(url, ADMIN) as api:
            cal = api.get("/api/v1/calibration/lfg").json()["calibration"]
        assert f"{cal['usable_lenses']} of " in _text(page, "lfg-cal-summary")
        page.screenshot(path=test_output_dir / "01-lfg-calibrated.png")
        page.goto("about:blank")
