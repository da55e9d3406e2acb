"""The sharded sweep path, bitwise: 8 XLA host devices in a subprocess.

Like is compared with like: XLA compiles each per-device batch size (and a batch on one device
without a mesh) to a different program, whose float32 results differ in the last bits, which
foot contacts amplify to ~5e-3 over 1.5 s. Both runs here give each device one condition: the
4 conditions padded to the 8 devices of one call, and 2 calls of 2 conditions on a 2-device
mesh. Equal then means bitwise equal; a sharding bug (order, padding, replication, chunks)
cannot hide in a tolerance.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

DEVICES = 8

CHILD = textwrap.dedent("""
    import sys
    import jax
    import numpy as np
    import sim_tiny
    from jexo.sim.batch import device_mesh
    assert len(jax.devices()) == {devices}, jax.devices()
    padded_rows, padded = sim_tiny.run(mesh=device_mesh())  # 4 conditions, 8 devices
    chunked_rows, chunked = sim_tiny.run(mesh=device_mesh(jax.devices()[:2]), chunk=2)
    assert [r["k_scale"] for r in padded_rows] == [r["k_scale"] for r in chunked_rows]
    np.savez(sys.argv[1], *jax.tree.leaves(padded))
    np.savez(sys.argv[2], *jax.tree.leaves(chunked))
""")


def _load(path):
    with np.load(path) as data:
        return [data[f"arr_{i}"] for i in range(len(data.files))]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharded")
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        f" --xla_force_host_platform_device_count={DEVICES}").strip()
    env["JAX_PLATFORMS"] = "cpu"
    tests = str(Path(__file__).parent)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [tests, env.get("PYTHONPATH")]))
    code = CHILD.format(devices=DEVICES)
    paths = [out / "padded.npz", out / "chunked.npz"]
    done = subprocess.run([sys.executable, "-c", code, *map(str, paths)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    return [_load(p) for p in paths]


def test_padded_and_chunked_sharded_sweeps_agree_bitwise(runs):
    padded, chunked = runs
    assert len(padded) == len(chunked) > 20
    for mine, theirs in zip(padded, chunked, strict=True):
        assert mine.shape[0] == 4  # the padding is dropped
        np.testing.assert_array_equal(mine, theirs)
    # The conditions differ (transparent, two stiffnesses): a mix-up would show.
    assert not np.array_equal(padded[0][0], padded[0][3])
