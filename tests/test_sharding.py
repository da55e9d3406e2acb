"""The sharded sweep path equals the unsharded one: 8 XLA host devices in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from sim_tiny import run

DEVICES = 8

CHILD = textwrap.dedent("""
    import sys
    import jax
    import numpy as np
    from sim_tiny import run
    from jexo.sim.rollout import device_mesh
    assert len(jax.devices()) == {devices}, jax.devices()
    rows, result = run(mesh=device_mesh())
    leaves = jax.tree.leaves(result)
    np.savez(sys.argv[1], *leaves)
""")


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharded") / "result.npz"
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        f" --xla_force_host_platform_device_count={DEVICES}").strip()
    env["JAX_PLATFORMS"] = "cpu"
    tests = str(Path(__file__).parent)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [tests, env.get("PYTHONPATH")]))
    code = CHILD.format(devices=DEVICES)
    done = subprocess.run([sys.executable, "-c", code, str(out)], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    with np.load(out) as data:
        return [data[f"arr_{i}"] for i in range(len(data.files))]


def test_sharded_sweep_equals_unsharded(sharded):
    _, result = run()  # one device, no mesh
    leaves = jax.tree.leaves(result)
    assert len(leaves) == len(sharded)
    for mine, theirs in zip(leaves, sharded, strict=True):
        # Each device runs the same per-condition program on its slice of the batch, but XLA
        # vectorises a batch of 4 and a per-device batch of 1 differently: float32 results
        # differ in the last bits (relative 1e-6), which foot contacts amplify over 1.5 s to
        # relative ~2e-4 in a few samples (a foot load). XLA does not promise bitwise
        # equality; a sharding bug (order, padding, replication) would show as O(1) errors.
        np.testing.assert_allclose(np.asarray(mine), theirs, rtol=1e-3, atol=1e-4)
