"""The sharded sweep path, bitwise: 8 XLA host devices in a subprocess.

Like is compared with like: XLA compiles each batch shape (a batch of 4 on one device, 8
over 8 devices, 2 over 2) to a different program, whose float32 results differ in the last
bits, which foot contacts amplify to ~5e-3 over 1.5 s. Both runs here are the same program
(4 conditions padded to a chunk over 8 devices) with the conditions in opposite orders, so
each condition runs on another device, beside other padding. Equal then
means bitwise equal; a sharding bug (order, padding, placement, gather) cannot hide in a
tolerance, and the rows must differ from each other (no replication of one condition).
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
    from jexo.sim.sweep import design, parse_spec, run_rows
    from jexo.sim.types import RolloutConfig
    from jexo.sim.x2_model import put_model
    assert len(jax.devices()) == {devices}, jax.devices()
    spec = parse_spec(sim_tiny.SPEC)
    rows = design(spec)

    def run(rows):
        return run_rows(put_model(), sim_tiny.params(), sim_tiny.controller(), rows, spec,
                        config=RolloutConfig(duration_s=spec.duration_s),
                        chunk=sim_tiny.CHUNK, mesh=device_mesh(), progress=False)

    forward_rows, forward = run(rows)
    backward_rows, backward = run(rows[::-1])
    design_of = [(r["closed"], r["k_scale"]) for r in forward_rows]
    assert design_of == [(r["closed"], r["k_scale"]) for r in backward_rows][::-1]
    np.savez(sys.argv[1], *jax.tree.leaves(forward))
    np.savez(sys.argv[2], *(x[::-1] for x in jax.tree.leaves(backward)))
""")



def sim_tiny_design():
    from sim_tiny import SPEC

    from jexo.sim.sweep import design, parse_spec

    return design(parse_spec(SPEC))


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
    paths = [out / "forward.npz", out / "backward.npz"]
    done = subprocess.run([sys.executable, "-c", code, *map(str, paths)], env=env,
                          capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-4000:]
    return [_load(p) for p in paths]


def test_the_sharded_sweep_gives_each_condition_its_row_bitwise(runs):
    forward, backward = runs
    assert len(forward) == len(backward) > 20
    for mine, theirs in zip(forward, backward, strict=True):
        assert mine.shape[0] == 4  # the padding is dropped
        np.testing.assert_array_equal(mine, theirs)
    # The conditions differ (transparent, two stiffnesses), so a mix-up or one condition
    # replicated would show: the closed-loop rows differ from each other and from the
    # transparent ones (which are one loop: K_S scales nothing without impedance).
    closed = [i for i, r in enumerate(sim_tiny_design()) if r["closed"]]
    for i in range(4):
        for j in range(i):
            differ = any(not np.array_equal(x[i], x[j]) for x in forward)
            assert differ == (i in closed or j in closed), (i, j)
