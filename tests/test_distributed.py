"""`jexo sweep --distributed`: 2 processes x 2 CPU devices give the table of 1 process x 4.

Every process is a real `jexo sweep` command (subprocesses on localhost, JAX's own
multi-process runtime with gloo collectives on CPU) over the tiny controller of
`tests/sim_tiny.py` saved as an artefact. Both runs give each device one condition (4
conditions, 4 devices), the same per-device program, so the rows must be identical.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sim_tiny

CLI = "import sys; from jexo.cli import main; sys.exit(main(sys.argv[1:]))"
TIMEOUT_S = 900


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(devices: int) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        f" --xla_force_host_platform_device_count={devices}").strip()
    tests = str(Path(__file__).parent)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [tests, env.get("PYTHONPATH")]))
    return env


def _sweep(run_dir: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-c", CLI, "sweep", "--model", str(run_dir), "--grid", sim_tiny.SPEC,
            "--samples", str(sim_tiny.N_SAMPLES), "--chunk", str(sim_tiny.CHUNK),
            "--out", str(out), *extra]


@pytest.fixture(scope="module")
def tiny_artefact(tmp_path_factory) -> Path:
    from jexo.models.artefact import ArtefactMeta, save_artefact

    run_dir = tmp_path_factory.mktemp("tiny_run")
    save_artefact(run_dir, sim_tiny.params(), ArtefactMeta(fem=sim_tiny.FEM, cpm=sim_tiny.CPM,
                                                           members=sim_tiny.MEMBERS))
    return run_dir


def test_two_processes_give_the_one_process_table_row_for_row(tiny_artefact, tmp_path):
    single, multi = tmp_path / "single", tmp_path / "multi"
    coordinator = f"127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen(_sweep(tiny_artefact, single), env=_env(4),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    procs += [subprocess.Popen(_sweep(tiny_artefact, multi, "--coordinator", coordinator,
                                      "--num-processes", "2", "--process-id", str(i)),
                               env=_env(2), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True) for i in range(2)]
    outputs = [p.communicate(timeout=TIMEOUT_S) for p in procs]
    errors = "\n".join(f"-- process {i}:\n{err[-3000:]}" for i, (_, err) in enumerate(outputs))
    assert all(p.returncode == 0 for p in procs), errors
    for name, (_, err) in zip(("1 x 4", "2 x 2 (0)", "2 x 2 (1)"), outputs, strict=True):
        print(name, *[line for line in err.splitlines() if "first rows after" in line])
    one = json.loads((single / "results.json").read_text())
    two = json.loads((multi / "results.json").read_text())
    assert len(one) == len(two) == 4
    assert one == two  # every value, bitwise (floats round-trip through JSON exactly)
    # The rows differ from each other (transparent, two stiffnesses): a mix-up would show.
    assert len({row["power_hip"] for row in one}) > 1
    # Each process logged its share; process 0 alone wrote the table.
    for i in range(2):
        assert f"[process {i}/2]" in outputs[1 + i][1] and "rows" in outputs[1 + i][1]
    assert "wrote" in outputs[1][0] and "wrote" not in outputs[2][0]


def test_a_process_that_cannot_join_names_the_coordinator(tiny_artefact, tmp_path):
    coordinator = f"127.0.0.1:{_free_port()}"  # nobody listens there
    start = time.perf_counter()
    done = subprocess.run(_sweep(tiny_artefact, tmp_path, "--coordinator", coordinator,
                                 "--num-processes", "2", "--process-id", "1",
                                 "--join-timeout", "5"),
                          env=_env(1), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode != 0
    assert coordinator in done.stderr and "could not join" in done.stderr, done.stderr[-2000:]
    assert time.perf_counter() - start < 120  # the timeout, not a hang


@pytest.mark.parametrize("args, message", [
    (("--coordinator", "127.0.0.1:1234"), "needs --num-processes and --process-id"),
    (("--num-processes", "2", "--process-id", "0"), "need --coordinator"),
    (("--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"),
     "not in 0..1"),
])
def test_incomplete_distributed_options_are_refused(args, message):
    from jexo.errors import DistributedError
    from jexo.sim.distributed import initialize

    options = dict(zip(args[::2], args[1::2], strict=True))
    with pytest.raises(DistributedError, match=message):
        initialize(options.get("--coordinator"),
                   int(options["--num-processes"]) if "--num-processes" in options else None,
                   int(options["--process-id"]) if "--process-id" in options else None)
