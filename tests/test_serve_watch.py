"""What can stall the server is counted: compilations after warm-up, collections, stalls."""

import gc
import json
import threading
import urllib.request

import numpy as np
import pytest
from _serve import SteppedClient, generated_log, log_samples, small_artefact

from jexo.propagate.command import CommandArrays
from jexo.serve.ramp import CommandRamp
from jexo.serve.server import JexoServer, load_realtime


class WeakTypedRamp(CommandRamp):
    """Hands the controller its phase advance as a Python float: a weak-typed argument, which
    jit traces and compiles again (the kind of change that stalls a loop for seconds)."""

    def tick(self, target, self_selected, dt):
        arrays = super().tick(target, self_selected, dt)
        return CommandArrays(arrays.mask, arrays.values, float(arrays.phase_advance))


def health(server) -> dict:
    with urllib.request.urlopen(f"{server.url}health", timeout=5) as response:
        return json.load(response)


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    return load_realtime(small_artefact(tmp_path_factory.mktemp("run")), deadline_s=5.0)


def test_the_compile_counter_sees_a_forced_retrace_and_nothing_else(realtime, tmp_path):
    samples = log_samples(generated_log(tmp_path, seconds=3.0))
    realtime.reset()
    server = JexoServer(realtime)
    server.start()
    try:
        with SteppedClient(server) as client:
            for _ in range(150):  # fills the window, steps, skips nothing
                client.exchange(next(samples))
            quiet = health(server)["watch"]
            server.udp.ramp = WeakTypedRamp()
            statuses = [client.exchange(next(samples)).status_name for _ in range(20)]
        forced = health(server)["watch"]
    finally:
        server.stop()
    assert quiet["compilations_after_warm_up"] == 0 and quiet["traces_after_warm_up"] == 0
    assert quiet["last_compilation"] is None or quiet["warmed_up_utc"] > quiet[
        "last_compilation"]["time_utc"]
    # The weak type is a new signature: traced and compiled once, on the step thread.
    assert forced["compilations_after_warm_up"] >= 1 and forced["traces_after_warm_up"] >= 1
    assert forced["last_compilation"]["thread"] == "jexo-step"
    assert forced["last_compilation"]["function"] == "jit(serve)"
    assert statuses[-1] == "ok"


def test_slow_pushes_are_kept_as_stalls_with_what_the_server_was_doing(realtime, tmp_path):
    samples = log_samples(generated_log(tmp_path, seconds=3.0))
    realtime.reset()
    server = JexoServer(realtime)
    server.watch.push_s = 0.0  # every push is a "stall": the record's form is under test
    server.watch.reply_s = 1e9  # (and no reply is, whatever the machine's load)
    server.start()
    try:
        with SteppedClient(server) as client:
            for _ in range(5):
                client.exchange(next(samples))
        body = health(server)
    finally:
        server.stop()
    watch = body["watch"]
    assert watch["stalls_total"] == 5 and len(watch["stalls"]) == 5
    stall = watch["stalls"][-1]
    assert stall["what"] == "push" and stall["ms"] > 0 and "T" in stall["time_utc"]
    assert set(stall["doing"]) == {"seq", "stepped", "step_skipped", "step_queue"}
    assert stall["doing"]["seq"] == 4
    assert len(watch["gc"]["collections_after_warm_up"]) == 3
    assert np.all(np.asarray(watch["gc"]["collections_after_warm_up"]) >= 0)


def test_collections_run_only_on_the_udp_thread_right_after_a_reply(realtime, tmp_path):
    """With collect_after_reply (jexo serve's), no thread starts a collection by allocating:
    every collection while serving is the UDP loop's, after its reply went out (this
    thread allocates plenty meanwhile), and the collector is back on after stop."""
    samples = log_samples(generated_log(tmp_path, seconds=3.0))
    started_on = []

    def on_gc(phase, info):
        if phase == "start":
            started_on.append((threading.current_thread().name, info["generation"]))

    realtime.reset()
    assert gc.isenabled()
    server = JexoServer(realtime, collect_after_reply=True)
    server.start()
    gc.callbacks.append(on_gc)
    kept = []  # survivors count toward generation 0's threshold; freed ones do not
    try:
        with SteppedClient(server) as client:
            for _ in range(60):
                client.exchange(next(samples))
                kept.extend([i] for i in range(1000))
            assert not gc.isenabled()
            policy = health(server)["watch"]["gc"]["policy"]
    finally:
        gc.callbacks.remove(on_gc)
        server.stop()
    assert gc.isenabled()
    assert policy == "after_reply"
    assert len(started_on) >= 30  # Python's own thresholds: one per 700 allocations
    assert {name for name, _ in started_on} == {"jexo-udp"}
    assert {generation for _, generation in started_on} >= {0, 1}
