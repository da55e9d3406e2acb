"""Screenshot of the therapist's page (docs/therapist_page.png) in Debian's headless Chromium.

Serves RUN_DIR, streams LOG in a loop at its own rate (as the exoskeleton would), opens
the page, overrides the right step clearance and advances the phase as a therapist would,
and saves the page after a few seconds of history::

    jexo generate --out /tmp/cohort --subjects 4 --minutes 1 --conditions transparent
    jexo train --data /tmp/cohort --out /tmp/run_tiny --config tiny
    python scripts/screenshot_page.py /tmp/run_tiny \
        /tmp/cohort/S02/S02_transparent_level01.csv docs/therapist_page.png
"""

from __future__ import annotations

import argparse
import threading
import time

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run"]


def stream(address, columns, stop: threading.Event) -> None:
    """Send the log's samples at their own pace, looping with the time base continued."""
    from jexo.serve.client import Client
    from jexo.serve.protocol import SENSOR_FIELDS

    time_s = columns["time"] - columns["time"][0]
    span = time_s[-1] + (time_s[1] - time_s[0])
    with Client(address) as client:
        start = time.monotonic()
        for repeat in range(10**6):
            for i, t in enumerate(time_s + repeat * span):
                if stop.is_set():
                    return
                time.sleep(max(0.0, start + t - time.monotonic()))
                client.exchange({"time": t, **{k: columns[k][i] for k in SENSOR_FIELDS}})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a trained run directory")
    parser.add_argument("log", help="an X2 log (CSV + sidecar) to stream")
    parser.add_argument("out", help="the PNG to write")
    parser.add_argument("--chromium", default="/usr/bin/chromium")
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    from jexo.data.log import read_trial
    from jexo.serve.server import JexoServer, load_realtime

    # A lenient deadline: the picture should show the page, not this machine's load.
    server = JexoServer(load_realtime(args.model, deadline_s=0.05))
    server.start()
    stop = threading.Event()
    feeder = threading.Thread(target=stream, daemon=True,
                              args=(server.udp_address, read_trial(args.log).columns, stop))
    feeder.start()
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=args.chromium,
                                                 args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 1500, "height": 780})
            page.goto(server.url)
            time.sleep(6)
            page.fill("#slider-step_clearance_r", "15")
            time.sleep(1)
            page.fill("#phase-advance", "5")
            time.sleep(5)
            page.mouse.click(5, 5)  # no focus ring on the last control
            page.wait_for_function("window.jexo.state.status === 'ok'")
            page.screenshot(path=args.out, full_page=True)
            browser.close()
    finally:
        stop.set()
        feeder.join()
        server.stop()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
