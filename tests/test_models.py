"""Heads against float64 numpy, stacked ensembles against a loop over single nets, cost."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_reference import cpm_head, fem_head

from jexo.models import (
    CPMConfig,
    FEMConfig,
    cpm_apply,
    cpm_ensemble_apply,
    cpm_ensemble_init,
    cpm_init,
    cpm_l2_penalty,
    ensemble_head,
    ensemble_shape,
    fem_apply,
    fem_ensemble_apply,
    fem_ensemble_init,
    fem_init,
    fit_channel_normalizer,
    fit_range_scaler,
    model_cost,
)
from jexo.models.flops import cpm_head_cost, fem_head_cost
from jexo.names import CHANNELS, FEATURES, OUTPUTS, WINDOW_LENGTH

SMALL_FEM = FEMConfig(hidden=4, dense=8)
SMALL_CPM = CPMConfig(widths=(16, 16, 16, 8))
MEMBERS = 6  # the real ensemble sizes: 6 x 12 FEM nets, 6 x 8 CPM nets


def as_numpy(params):
    """Host copies, so the reference loop slices without dispatching a jax op per net."""
    return jax.tree_util.tree_map(np.asarray, params)


def random_window(seed=0, cfg=SMALL_FEM):
    return jax.random.normal(jax.random.PRNGKey(seed), (cfg.window_length, cfg.channels))


# --- heads ------------------------------------------------------------------------------
def test_fem_head_matches_float64_numpy():
    params = fem_init(jax.random.PRNGKey(1), SMALL_FEM)
    window = random_window()
    got = float(jax.jit(fem_apply, static_argnums=2)(params, window, SMALL_FEM))
    assert -1 < got < 1
    np.testing.assert_allclose(got, fem_head(params, window), rtol=1e-5, atol=1e-6)


def test_cpm_head_matches_float64_numpy():
    params = cpm_init(jax.random.PRNGKey(2), SMALL_CPM)
    x = jax.random.normal(jax.random.PRNGKey(3), (len(FEATURES),))
    got = float(cpm_apply(params, x, SMALL_CPM))
    np.testing.assert_allclose(got, cpm_head(params, x), rtol=1e-5, atol=1e-6)


def test_training_mode_adds_noise_and_dropout_only_when_asked():
    fem_p = fem_init(jax.random.PRNGKey(1), SMALL_FEM)
    cpm_p = cpm_init(jax.random.PRNGKey(2), SMALL_CPM)
    window, x = random_window(), jnp.linspace(-1, 1, len(FEATURES))
    key = jax.random.PRNGKey(9)
    for head, p, inp, cfg in ((fem_apply, fem_p, window, SMALL_FEM),
                              (cpm_apply, cpm_p, x, SMALL_CPM)):
        apply = jax.jit(head, static_argnums=2, static_argnames="train")
        clean = apply(p, inp, cfg)
        noisy = apply(p, inp, cfg, key=key, train=True)
        assert noisy != clean
        assert apply(p, inp, cfg, key=key, train=True) == noisy  # same key, same draw
        quiet = dataclasses.replace(cfg, noise_std=0.0, **({"dropout": 0.0} if cfg is SMALL_CPM
                                                          else {}))
        np.testing.assert_allclose(apply(p, inp, quiet, key=key, train=True), clean, rtol=1e-6)
        with pytest.raises(ValueError, match="key"):
            head(p, inp, cfg, train=True)


def test_inference_graph_carries_no_training_randomness():
    fem_p = jax.eval_shape(lambda: fem_ensemble_init(jax.random.PRNGKey(0), SMALL_FEM, 2, 3))
    cpm_p = jax.eval_shape(lambda: cpm_ensemble_init(jax.random.PRNGKey(0), SMALL_CPM, 2, 3))
    window, batch = random_window(), jnp.zeros((4, len(FEATURES)))
    inference = str(jax.make_jaxpr(
        lambda f, c: (fem_ensemble_apply(f, window, SMALL_FEM),
                      cpm_ensemble_apply(c, batch, SMALL_CPM)))(fem_p, cpm_p))
    training = str(jax.make_jaxpr(
        lambda f, c, k: (fem_ensemble_apply(f, window, SMALL_FEM, key=k, train=True),
                         cpm_ensemble_apply(c, batch, SMALL_CPM, key=k, train=True)))(
        fem_p, cpm_p, jax.random.PRNGKey(0)))
    assert "random_bits" in training or "threefry" in training
    assert "random_bits" not in inference and "threefry" not in inference


def test_l2_penalty_is_coefficient_times_squared_hidden_kernels():
    params = cpm_init(jax.random.PRNGKey(2), SMALL_CPM)
    expected = SMALL_CPM.l2 * sum(
        np.sum(np.asarray(params[f"dense_{k}"]["w"], np.float64) ** 2) for k in range(4)
    )
    np.testing.assert_allclose(float(cpm_l2_penalty(params, SMALL_CPM)), expected, rtol=1e-5)


# --- stacked ensembles == a plain loop over single nets --------------------------------
@pytest.mark.parametrize("jit", [False, True])
def test_fem_ensemble_equals_loop_over_72_nets(jit):
    params = fem_ensemble_init(jax.random.PRNGKey(4), SMALL_FEM, MEMBERS, len(FEATURES))
    assert ensemble_shape(params) == (MEMBERS, len(FEATURES))
    assert params["lstm1"]["w_in"].shape == (MEMBERS, 12, 2, len(CHANNELS), 16)
    window = random_window(5)
    apply = jax.jit(fem_ensemble_apply, static_argnums=2) if jit else fem_ensemble_apply
    stacked = np.asarray(apply(params, window, SMALL_FEM))
    single = jax.jit(fem_apply, static_argnums=2)
    host = as_numpy(params)
    loop = np.array([[single(ensemble_head(host, m, f), window, SMALL_FEM)
                      for f in range(12)] for m in range(MEMBERS)])
    assert stacked.shape == (MEMBERS, 12)
    np.testing.assert_allclose(stacked, loop, rtol=1e-5, atol=1e-6)
    assert len(np.unique(loop.round(6))) == loop.size  # 72 distinct nets, not one copied


@pytest.mark.parametrize("jit", [False, True])
def test_cpm_ensemble_equals_loop_over_48_nets(jit):
    params = cpm_ensemble_init(jax.random.PRNGKey(6), SMALL_CPM, MEMBERS, len(OUTPUTS))
    batch = jax.random.normal(jax.random.PRNGKey(7), (5, len(FEATURES)))
    apply = jax.jit(cpm_ensemble_apply, static_argnums=2) if jit else cpm_ensemble_apply
    stacked = np.asarray(apply(params, batch, SMALL_CPM))
    single = jax.jit(cpm_apply, static_argnums=2)
    host = as_numpy(params)
    loop = np.array([[[single(ensemble_head(host, m, o), x, SMALL_CPM) for x in batch]
                      for o in range(8)] for m in range(MEMBERS)])
    assert stacked.shape == (MEMBERS, 8, 5)
    np.testing.assert_allclose(stacked, loop, rtol=1e-5, atol=1e-6)
    assert len(np.unique(loop[:, :, 0].round(6))) == MEMBERS * 8  # 48 distinct nets


def test_training_mode_ensembles_draw_independent_noise_per_net():
    fem_p = fem_ensemble_init(jax.random.PRNGKey(4), SMALL_FEM, 2, 3)
    cpm_p = cpm_ensemble_init(jax.random.PRNGKey(6), SMALL_CPM, 2, 3)
    key = jax.random.PRNGKey(8)
    window = random_window()
    batch = jnp.tile(jax.random.normal(key, (1, len(FEATURES))), (4, 1))  # identical rows

    @jax.jit
    def noise(fem_p, cpm_p):
        return (fem_ensemble_apply(fem_p, window, SMALL_FEM, key=key, train=True)
                - fem_ensemble_apply(fem_p, window, SMALL_FEM),
                cpm_ensemble_apply(cpm_p, batch, SMALL_CPM, key=key, train=True)
                - cpm_ensemble_apply(cpm_p, batch, SMALL_CPM))

    fem_noise, cpm_noise = (np.asarray(a) for a in noise(fem_p, cpm_p))
    assert len(np.unique(fem_noise.round(7))) == fem_noise.size
    # Identical inputs in the batch still get different noise/dropout per sample and net.
    assert len(np.unique(cpm_noise.round(7))) == cpm_noise.size


# --- normalisation -----------------------------------------------------------------------
def test_range_scaler_puts_training_data_inside_and_inverts():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(500, len(FEATURES))) * 3 + 7
    phase = rng.uniform(0, 2 * np.pi, 500)
    values[:, [0, 6]], values[:, [1, 7]] = np.cos(phase)[:, None], np.sin(phase)[:, None]
    scaler = fit_range_scaler(values, FEATURES, margin=0.1)
    z = np.asarray(scaler.normalize(jnp.asarray(values)))
    fitted = [k for k in range(len(FEATURES)) if k not in (0, 1, 6, 7)]
    assert np.abs(z[:, fitted]).max() <= 1 / 1.1 + 1e-6
    assert np.abs(z).max() <= 1 + 1e-6
    np.testing.assert_array_equal(np.asarray(scaler.center)[[0, 1, 6, 7]], 0.0)  # phase_*
    np.testing.assert_array_equal(np.asarray(scaler.half_range)[[0, 1, 6, 7]], 1.0)
    back = np.asarray(scaler.denormalize(jnp.asarray(z)))
    np.testing.assert_allclose(back, values, rtol=1e-5, atol=1e-5)


def test_channel_normalizer_standardises_training_samples():
    rng = np.random.default_rng(1)
    windows = rng.normal(size=(40, WINDOW_LENGTH, len(CHANNELS))) * np.arange(1, 16) + 5
    windows[:, :, 3] = 2.0  # a constant channel must not divide by zero
    norm = fit_channel_normalizer(windows)
    z = np.asarray(norm.normalize(jnp.asarray(windows))).reshape(-1, len(CHANNELS))
    assert np.all(np.isfinite(z))
    np.testing.assert_allclose(np.delete(z.mean(0), 3), 0, atol=1e-4)
    np.testing.assert_allclose(np.delete(z.std(0), 3), 1, atol=1e-4)


# --- parameter counts and FLOPs ----------------------------------------------------------
def test_parameter_counts_equal_the_leaves():
    fem_cfg, cpm_cfg = FEMConfig(), CPMConfig()
    cost = model_cost(fem_cfg, cpm_cfg, MEMBERS, n_samples=32)
    for init, cfg, heads, counted in ((fem_ensemble_init, fem_cfg, 12, cost.fem_params),
                                      (cpm_ensemble_init, cpm_cfg, 8, cost.cpm_params)):
        shapes = jax.eval_shape(lambda i=init, c=cfg, h=heads: i(jax.random.PRNGKey(0), c,
                                                                    MEMBERS, h))
        assert sum(leaf.size for leaf in jax.tree_util.tree_leaves(shapes)) == counted


def xla_flops(fn, *args):
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return cost["flops"] + cost.get("transcendentals", 0.0)


def test_flop_counts_agree_with_xla_cost_analysis():
    fem_cfg = FEMConfig(hidden=16, dense=16, window_length=10, unroll=10)  # XLA sees all steps
    fem_p = fem_init(jax.random.PRNGKey(0), fem_cfg)
    xla_fem = xla_flops(lambda p, w: fem_apply(p, w, fem_cfg), fem_p, random_window(0, fem_cfg))
    assert fem_head_cost(fem_cfg).flops == pytest.approx(xla_fem, rel=0.1)
    cpm_p = cpm_init(jax.random.PRNGKey(0), CPMConfig())
    xla_cpm = xla_flops(lambda p, x: cpm_apply(p, x), cpm_p, jnp.ones(len(FEATURES)))
    assert cpm_head_cost(CPMConfig()).flops == pytest.approx(xla_cpm, rel=0.02)
