"""The fleet dashboard in a real headless Chromium: it loads, shows the venue, and a fix posted for a device
appears on the page live (simulate → fix over HTTP → watch the page).

Driven by Playwright for Python against Debian's Chromium (``/usr/bin/chromium``; `.ci/run` installs the
package when it is missing and the machine can). Without the browser or Playwright the test is skipped and
says why; the page's own rules (no key in any URL, its CSP) are checked without a browser in test_live.py.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest

from app.config import Settings
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_powers
from tests.helpers.database import Keys
from tests.helpers.live_server import live_server

CHROMIUM = Path("/usr/bin/chromium")
playwright_sync = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed")
pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists() and shutil.which("chromium") is None,
    reason="no Chromium at /usr/bin/chromium (Debian package chromium; .ci/run installs it when it can)",
)
#: flags for a headless Chromium on a machine without a network or a GPU: no sandbox (root in CI), no
#: background connections (each is refused here and slows the start), a fresh profile
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync",
]  # fmt: skip
#: the page's first load, its WebSocket and the first update arrive well within this on a loaded CI machine
WAIT_MS = 15_000


def _pd_body(room: dict, device: str) -> dict:
    position = np.array([[1.2, 1.8, 0.75]])
    samples = simulate_powers(
        position, paper_c_leds(), paper_c_receiver(), np.random.default_rng(5), snr_db=40.0
    )
    measurements = [
        {"led_id": led["id"], "power": float(p), "sigma": float(s)}
        for led, p, s in zip(room["leds"], samples.measured[0], samples.sigmas[0], strict=True)
    ]
    return {"measurements": measurements, "device_id": device, "known_height_m": 0.75}


def test_the_dashboard_shows_the_venue_and_a_device_streamed_in(
    settings: Settings, keys: Keys, room_c: dict
) -> None:
    venue = room_c["venue"]
    device = "browser-cart-7"
    errors: list[str] = []
    with live_server(settings) as base, playwright_sync.sync_playwright() as pw:
        executable = str(CHROMIUM if CHROMIUM.exists() else shutil.which("chromium"))
        browser = pw.chromium.launch(executable_path=executable, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            page.on("pageerror", lambda error: errors.append(f"page error: {error}"))
            # Chromium logs every 4xx fetch as a console error ("Failed to load resource"): a venue without a path
            # graph answers its /paths with 404, which the page expects; any other console error is a failure
            page.on("console", lambda m: errors.append(f"console: {m.text}")
                    if m.type == "error" and not m.text.startswith("Failed to load resource") else None)  # fmt: skip
            # … and the only failed requests allowed are those 404s (and a route asked of a venue without a graph)
            page.on("response", lambda r: errors.append(f"HTTP {r.status} {r.url}")
                    if r.status >= 400 and not (r.status == 404 and r.url.endswith(("/paths", "/routes"))) else None)  # fmt: skip
            page.goto(f"{base}/dashboard")
            assert page.title() == "VLP fleet dashboard"
            # the viewer key goes in the key field (sessionStorage, headers): never into a URL
            page.fill("#key", keys.viewer["X-API-Key"])
            page.press("#key", "Tab")  # leaving the field is the change that loads the venues
            page.wait_for_selector(f"#venue option[value='{venue['id']}']", state="attached", timeout=WAIT_MS)
            page.select_option("#venue", str(venue["id"]))
            page.wait_for_function(
                "name => document.querySelector('#status').textContent === 'live: ' + name",
                arg=venue["name"], timeout=WAIT_MS,
            )  # fmt: skip
            # the key field's change event again (leaving it, re-entering the same key) keeps the chosen venue
            # (the page once reloaded the list and fell back to the first venue)
            page.dispatch_event("#key", "change")
            page.wait_for_timeout(500)
            assert page.input_value("#venue") == str(venue["id"])
            assert page.inner_text("#status") == f"live: {venue['name']}"
            # a device's fix, posted over HTTP as a cart would, reaches the open page over its WebSocket
            response = httpx.post(
                f"{base}/v1/venues/{venue['id']}/fixes/pd", json=_pd_body(room_c, device), headers=keys.device
            )
            assert response.status_code == 200, response.text
            fix = response.json()
            assert fix["position"] is not None, fix
            # the list is rebuilt every second (ages): locators re-find the row instead of holding a stale node
            row = page.locator("#devices tbody tr", has_text=device)
            row.wait_for(timeout=WAIT_MS)
            cells = row.locator("td")
            assert cells.count() == 3 and cells.nth(0).inner_text() == device
            # the ±95 % cell shows the tracked location's accuracy radius, in metres
            accuracy = cells.nth(2).inner_text()
            assert re.fullmatch(r"\d+\.\d\d m", accuracy), accuracy
            # the map is drawn: the device's marker leaves non-background pixels on the canvas
            drawn = page.evaluate(
                """() => { const c = document.querySelector('#map'); const g = c.getContext('2d');
                   const d = g.getImageData(0, 0, c.width, c.height).data; let n = 0;
                   for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0) n++; return n; }"""
            )
            assert drawn > 100
            # selecting the device and clicking the map asks for a route; the page shows the answer
            row.click()
            page.click("#map", position={"x": 400, "y": 300})
            assert page.input_value("#venue") == str(venue["id"])  # clicking elsewhere keeps the chosen venue
            page.wait_for_function(
                "() => document.querySelector('#route').textContent !== ''", timeout=WAIT_MS
            )
            assert page.inner_text("#route").startswith("route")
            assert keys.viewer["X-API-Key"] not in page.url
            # a device names itself: an id that is markup is shown as text and never runs
            hostile = '<img src=x onerror="window.__pwned=1">'
            response = httpx.post(
                f"{base}/v1/venues/{venue['id']}/fixes/pd",
                json=_pd_body(room_c, hostile),
                headers=keys.device,
            )
            assert response.status_code == 200, response.text
            page.locator("#devices tbody tr", has_text=hostile).wait_for(timeout=WAIT_MS)
            page.wait_for_timeout(300)
            assert page.evaluate("() => window.__pwned") is None
            assert page.locator("#devices tbody img").count() == 0
        finally:
            browser.close()
    assert not errors, errors
