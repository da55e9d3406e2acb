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


# --- the default design: one temporal-convolution net per member, 12 outputs ------------
SMALL_CONV = FEMConfig(arch="conv", conv_widths=(5, 6, 4), conv_kernel=3,
                       conv_dilations=(1, 2, 3), dense=7)


def conv_net_float64(params, window, cfg):
    """Plain loops in float64: y[t, o] = b[o] + sum_j sum_i x[t + j d, i] w[j, i, o]."""
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    h = np.asarray(window, np.float64)
    for layer, d in enumerate(cfg.conv_dilations):
        w, b = p[f"conv_{layer}"]["w"], p[f"conv_{layer}"]["b"]
        k = w.shape[0]
        out = np.zeros((h.shape[0] - (k - 1) * d, w.shape[2]))
        for t in range(out.shape[0]):
            for j in range(k):
                out[t] += h[t + j * d] @ w[j]
        h = np.maximum(out + b, 0.0)
    flat = h.reshape(-1)  # time-major: all channels of t = 0 first
    hid = np.maximum(flat @ p["dense"]["w"] + p["dense"]["b"], 0.0)
    return np.tanh(hid @ p["out"]["w"] + p["out"]["b"])


def test_conv_fem_matches_float64_numpy_for_every_member():
    params = fem_ensemble_init(jax.random.PRNGKey(4), SMALL_CONV, 3)
    assert params["out"]["b"].shape == (3, len(FEATURES))  # leaves: (member, ...)
    window = random_window(5, SMALL_CONV)
    got = np.asarray(jax.jit(fem_ensemble_apply, static_argnums=2)(params, window, SMALL_CONV))
    assert got.shape == (3, len(FEATURES))
    want = np.stack([conv_net_float64(ensemble_head_member(params, m), window, SMALL_CONV)
                     for m in range(3)])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def ensemble_head_member(params, m):
    return jax.tree_util.tree_map(lambda a: a[m], params)


def test_conv_fem_training_noise_only_when_asked_and_config_checks():
    params = fem_ensemble_init(jax.random.PRNGKey(4), SMALL_CONV, 2)
    window = random_window(6, SMALL_CONV)
    clean = fem_ensemble_apply(params, window, SMALL_CONV)
    noisy = fem_ensemble_apply(params, window, SMALL_CONV, key=jax.random.key(0), train=True)
    assert 0 < float(jnp.abs(noisy - clean).max()) < 0.1
    assert not np.allclose(noisy[0], noisy[1])  # the members would be the same net otherwise
    with pytest.raises(ValueError, match="need more than"):
        fem_ensemble_init(jax.random.PRNGKey(0), FEMConfig(arch="conv", conv_kernel=9,
                                                           conv_dilations=(2, 2, 2)), 1)
    with pytest.raises(ValueError, match="arch"):
        FEMConfig(arch="transformer")
    # JSON turns tuples into lists; the config must stay a hashable jit static argument.
    assert hash(FEMConfig(arch="conv", conv_widths=[8, 8], conv_dilations=[1, 2]))


def test_batched_paper_layout_equals_per_net_vmap_with_gradients():
    from jexo.models.fem_batched import fem_members_apply

    params = fem_ensemble_init(jax.random.PRNGKey(7), SMALL_FEM, 2, 3)
    x = jax.random.normal(jax.random.PRNGKey(8), (2, 4, WINDOW_LENGTH, len(CHANNELS)))
    y = jax.random.uniform(jax.random.PRNGKey(9), (2, 3, 4), minval=-0.5, maxval=0.5)

    def per_net(p):  # member m's heads on member m's own batch, net by net
        out = jnp.stack([jax.vmap(lambda w, m=m: fem_ensemble_apply(p, w, SMALL_FEM)[m])(x[m])
                         for m in range(2)])  # (M, B, F)
        return jnp.swapaxes(out, 1, 2)

    np.testing.assert_allclose(fem_members_apply(params, x), per_net(params), atol=2e-6)
    np.testing.assert_allclose(fem_members_apply(params, x, member_by_member=False),
                               per_net(params), atol=2e-6)
    loss = lambda f: lambda p: jnp.sum((f(p) - y) ** 2)  # noqa: E731
    g_batched = jax.grad(loss(lambda p: fem_members_apply(p, x)))(params)
    g_ref = jax.grad(loss(per_net))(params)
    for a, b in zip(jax.tree.leaves(g_batched), jax.tree.leaves(g_ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_paper_preset_builds_steps_and_round_trips_like_the_default(tmp_path):
    from jexo.models.artefact import (
        ArtefactMeta,
        init_controller_params,
        load_artefact,
        save_artefact,
    )
    from jexo.propagate.command import Command
    from jexo.propagate.step import StepConfig, step
    from jexo.train.config import preset

    window = random_window(3)
    for name in ("paper", "default"):
        cfg = preset(name)
        params = init_controller_params(jax.random.PRNGKey(0), cfg.fem, SMALL_CPM, 2)
        refs = [step(params, window, Command().arrays(), jax.random.key(0),
                     config=StepConfig(impl=impl, fem=cfg.fem, cpm=SMALL_CPM, n_samples=8))
                for impl in ("reference", "auto")]
        for a, b in zip(refs[0], refs[1], strict=True):
            assert np.all(np.isfinite(a))
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
        meta = ArtefactMeta(fem=cfg.fem, cpm=SMALL_CPM, members=2)
        save_artefact(tmp_path / name, params, meta)
        restored, restored_meta = load_artefact(tmp_path / name)
        assert restored_meta.fem == cfg.fem
        for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(params), strict=True):
            np.testing.assert_array_equal(a, b)
