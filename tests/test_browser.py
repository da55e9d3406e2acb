"""The therapist's page in a real browser (Debian's headless Chromium through Playwright).

A server runs on a small random-weight controller, with a page token, and a UDP client
streams a generated 333 Hz log into it at ~333 Hz; the browser logs in with the token (the
URL jexo serve prints, or the login form), the page must show changing features, and moving
a slider must change the references that UDP client receives (through the ramp). The test
never downloads a browser: it skips when /usr/bin/chromium is missing
(scripts/screenshot_page.py makes docs/therapist_page.png).
"""

import json
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from _serve import generated_log, log_samples, small_artefact

from jexo.names import FEATURES
from jexo.serve.client import Client
from jexo.serve.ramp import RAMP_RATES, CommandRamp
from jexo.serve.server import JexoServer, load_realtime

TOKEN = "browser-test-token-0123456789"
FAST_RAMP = CommandRamp({kind: 0.5 for kind in RAMP_RATES}, 20.0)  # ~1 s ramps in the test

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run"]

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason="Debian Chromium is not installed at /usr/bin/chromium (apt-get install chromium); "
    "this test never downloads a browser")


class Feeder:
    """Streams the log to the server at ``rate_hz`` and keeps the latest reference."""

    def __init__(self, address, log_path, rate_hz: float = 333.0):
        self.log_path = log_path
        self.client = Client(address, timeout_s=2)
        self.period_s = 1.0 / rate_hz
        self.latest = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self):
        next_tick = time.monotonic()
        for sample in log_samples(self.log_path, repeat=1000):
            if self.stop.is_set():
                break
            self.latest = self.client.exchange(sample)
            next_tick += self.period_s
            time.sleep(max(0.0, next_tick - time.monotonic()))

    def wait_for(self, predicate, timeout_s: float = 10.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            reference = self.latest
            if reference is not None and predicate(reference):
                return reference
            time.sleep(0.01)
        raise AssertionError(f"no reference satisfied the condition within {timeout_s} s; "
                             f"last: {self.latest}")


@pytest.fixture(scope="module")
def live_server(tmp_path_factory):
    controller = load_realtime(small_artefact(tmp_path_factory.mktemp("run")), deadline_s=5.0)
    server = JexoServer(controller, token=TOKEN, ramp=FAST_RAMP)
    server.start()
    feeder = Feeder(server.udp_address, generated_log(tmp_path_factory.mktemp("log")))
    feeder.thread.start()
    yield server, feeder
    feeder.stop.set()
    feeder.thread.join()
    feeder.client.close()
    server.stop()


@pytest.fixture(scope="module")
def page(live_server):
    sync_api = pytest.importorskip("playwright.sync_api")
    server, _ = live_server
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport={"width": 1500, "height": 780})
        errors = []
        page.on("pageerror", lambda err: errors.append(str(err)))
        page.goto(server.login_url)  # the URL jexo serve prints: token -> cookie -> page
        assert page.url == server.url  # the token left the address bar
        yield page, browser
        browser.close()
        assert not errors, errors


def test_page_without_the_token_asks_for_it_and_the_form_logs_in(page, live_server):
    server, _ = live_server
    _, browser = page
    fresh = browser.new_context().new_page()  # no cookie
    fresh.goto(server.url)
    assert "needs its token" in fresh.inner_text("body").lower()
    assert fresh.query_selector("#overrides") is None
    fresh.fill("#token", "not-the-token-0123456789")
    fresh.click("button[type=submit]")
    fresh.wait_for_function("document.querySelector('#error').innerText === 'wrong token'")
    fresh.fill("#token", TOKEN)
    fresh.click("button[type=submit]")
    fresh.wait_for_selector("#slider-step_length_l")
    fresh.wait_for_function("window.jexo.frames > 2")  # its websocket is streaming
    assert fresh.get_attribute("#slider-step_length_l", "min") == "10"  # COMMAND_RANGES
    assert fresh.get_attribute("#slider-step_length_l", "max") == "70"
    fresh.context.close()


def test_page_shows_changing_features(page, live_server):
    _, feeder = live_server
    page, _ = page
    feeder.wait_for(lambda r: r.status_name == "ok")
    page.wait_for_function("window.jexo.frames > 5 && window.jexo.state.status === 'ok'")
    readouts = set()
    for _ in range(20):
        readouts.add(page.inner_text("#readout-step_length")
                     + page.inner_text("#live-step_height_r"))
        if len(readouts) > 2:
            break
        time.sleep(0.15)
    assert len(readouts) > 2, readouts  # the features move as the log streams
    assert page.inner_text("#status") == "ok"
    assert "Nm/rad" in page.inner_text("#K-hip_l")
    assert page.inner_text("#phase-l").endswith("%")


def test_slider_changes_the_references_the_udp_client_receives(page, live_server):
    server, feeder = live_server
    page, _ = page
    index = FEATURES.index("step_length_l")
    target = np.float32(0.34)  # the step computes in float32: the override arrives exactly
    assert feeder.wait_for(lambda r: r.status_name == "ok").mu_f[index] != target

    page.fill("#slider-step_length_l", "34")  # clinical units: cm
    feeder.wait_for(lambda r: r.mu_f[index] == target)
    assert page.is_checked("#on-step_length_l")
    request = urllib.request.Request(f"{server.url}api/changes",
                                     headers={"Authorization": f"Bearer {TOKEN}"})
    changes = json.load(urllib.request.urlopen(request, timeout=5))
    last = changes[-1]
    assert last["action"] == "override" and last["feature"] == "step_length_l"
    assert last["value"] == pytest.approx(0.34) and abs(last["time_unix_s"] - time.time()) < 30
    page.wait_for_function("document.querySelector('#changes').innerText.includes('step_length_l')")

    page.fill("#phase-advance", "10")
    page.wait_for_function("document.querySelector('#changes').innerText.includes('phase')")
    assert server.session.command["phase_advance"] == 10.0
    assert server.session.command["overrides"] == {"step_length_l": pytest.approx(0.34)}

    page.click("#reset")
    feeder.wait_for(lambda r: r.mu_f[index] != target)
    page.wait_for_function("!document.querySelector('#on-step_length_l').checked")
    assert server.session.command == {"overrides": {}, "phase_advance": 0.0}
