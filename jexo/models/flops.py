"""Parameter counts and FLOPs per controller call, for benchmarks (FLOP/s achieved).

FLOPs count a multiply-add as 2 (``matmul``) and each elementwise op (bias add, activation,
LSTM cell arithmetic) as 1 (``total`` = matmul + elementwise). One call = the FEM ensemble
on one window plus the CPM ensemble on N feature samples (the controller step's work, minus
the small Gaussian fits). At h=32, dense=64, CPM (128, 64, 32, 16), 6 members this gives
213.6 / 219.1 MFLOP (matmul / total) at N=32 and 478.2 / 488.9 at N=256, within 1.5 % of
the performance issue's reference (216 and 483 MFLOP); the FEM is 44 MiB of f32 weights.
"""

from __future__ import annotations

from typing import NamedTuple

from jexo.models.cpm import DEFAULT_CPM_CONFIG, CPMConfig
from jexo.models.ensemble import DEFAULT_MEMBERS
from jexo.models.fem import DEFAULT_FEM_CONFIG, FEMConfig
from jexo.names import FEATURES, OUTPUTS


class HeadCost(NamedTuple):
    """Cost of one head on one example."""

    params: int
    matmul_flops: int
    elementwise_flops: int

    @property
    def flops(self) -> int:
        return self.matmul_flops + self.elementwise_flops


def _dense(n_in: int, n_out: int, activation: bool = True) -> HeadCost:
    # bias add, plus one op per output for the activation
    return HeadCost(n_in * n_out + n_out, 2 * n_in * n_out, n_out * (2 if activation else 1))


def _bilstm(steps: int, n_in: int, hidden: int) -> HeadCost:
    gates = 4 * hidden
    params = 2 * (n_in * gates + hidden * gates + gates)
    matmul = 2 * steps * (2 * n_in * gates + 2 * hidden * gates)
    # per step and direction: bias + recurrent add (2 x 4H), 4H activations,
    # c = f*c + i*g (3H), tanh(c) (H), h = o * tanh(c) (H)
    elementwise = 2 * steps * (3 * gates + 5 * hidden)
    return HeadCost(params, matmul, elementwise)


def _sum(costs: list[HeadCost]) -> HeadCost:
    return HeadCost(*(sum(c[i] for c in costs) for i in range(3)))


def fem_head_cost(cfg: FEMConfig = DEFAULT_FEM_CONFIG) -> HeadCost:
    """One FEM head on one window."""
    t, h = cfg.window_length, cfg.hidden
    return _sum([
        _bilstm(t, cfg.channels, h),
        _bilstm(t, 2 * h, h),
        _dense(t * 2 * h, cfg.dense),
        _dense(cfg.dense, 1),  # tanh output
    ])


def cpm_head_cost(cfg: CPMConfig = DEFAULT_CPM_CONFIG) -> HeadCost:
    """One CPM head on one feature vector."""
    sizes = (cfg.inputs, *cfg.widths, 1)
    return _sum([_dense(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True)])


class ModelCost(NamedTuple):
    """Whole-ensemble cost of one controller call."""

    members: int
    n_samples: int
    fem_params: int
    cpm_params: int
    fem_flops: int  # FEM ensemble, one window (total)
    cpm_flops: int  # CPM ensemble, n_samples feature vectors (total)
    fem_matmul_flops: int
    cpm_matmul_flops: int

    @property
    def flops(self) -> int:
        return self.fem_flops + self.cpm_flops


def model_cost(
    fem_cfg: FEMConfig = DEFAULT_FEM_CONFIG,
    cpm_cfg: CPMConfig = DEFAULT_CPM_CONFIG,
    members: int = DEFAULT_MEMBERS,
    n_samples: int = 256,
    fem_heads: int = len(FEATURES),
    cpm_heads: int = len(OUTPUTS),
) -> ModelCost:
    """Parameters and FLOPs of the FEM ensemble (one window) and CPM ensemble (N samples)."""
    fem, cpm = fem_head_cost(fem_cfg), cpm_head_cost(cpm_cfg)
    n_fem, n_cpm = members * fem_heads, members * cpm_heads
    return ModelCost(
        members=members,
        n_samples=n_samples,
        fem_params=n_fem * fem.params,
        cpm_params=n_cpm * cpm.params,
        fem_flops=n_fem * fem.flops,
        cpm_flops=n_cpm * n_samples * cpm.flops,
        fem_matmul_flops=n_fem * fem.matmul_flops,
        cpm_matmul_flops=n_cpm * n_samples * cpm.matmul_flops,
    )


def format_cost(cost: ModelCost) -> str:
    """A small printable table of a :class:`ModelCost`."""
    rows = [
        ("FEM ensemble (1 window)", cost.fem_params, cost.fem_matmul_flops, cost.fem_flops),
        (f"CPM ensemble (N={cost.n_samples})", cost.cpm_params, cost.cpm_matmul_flops,
         cost.cpm_flops),
        ("total", cost.fem_params + cost.cpm_params,
         cost.fem_matmul_flops + cost.cpm_matmul_flops, cost.flops),
    ]
    lines = [f"{'':28s}{'params':>12s}{'MiB f32':>9s}{'matmul MFLOP':>14s}{'MFLOP':>9s}"]
    for name, params, matmul, total in rows:
        lines.append(f"{name:28s}{params:12,d}{params * 4 / 2**20:9.1f}"
                     f"{matmul / 1e6:14.1f}{total / 1e6:9.1f}")
    return "\n".join(lines)
