"""The ensemble trainer, member subsets, augmentation, and an end-to-end tiny run."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jexo.models.cpm import CPMConfig, cpm_apply, cpm_init
from jexo.names import OUTPUTS
from jexo.train.augment import AugmentConfig, interpolate_pairs
from jexo.train.ensemble_trainer import make_ensemble_trainer, shuffled_member_batches
from jexo.train.subsets import member_sample_mask, member_subjects, split_subjects

# Deterministic head (no noise, no dropout) so a plain reference needs no key bookkeeping.
CFG = CPMConfig(widths=(6, 5, 4, 3), dropout=0.0, noise_std=0.0)
M, H, B = 2, 3, 8
PATIENCE = 2


def apply_head(params, x, *, key=None, train=False):
    return cpm_apply(params, x, CFG, key=key, train=train)


def stacked_params(seed=0, members=M, heads=H):
    keys = jax.random.split(jax.random.key(seed), members * heads).reshape(members, heads)
    return jax.vmap(jax.vmap(lambda k: cpm_init(k, CFG)))(keys)


def net(params, m, h):
    return jax.tree.map(lambda a: a[m, h], params)


@pytest.fixture(scope="module")
def trainer():
    """One trainer for the unit tests, so its jitted step compiles once."""
    return make_ensemble_trainer(apply_head, optax.adam(1e-2), patience=PATIENCE)


def test_stacked_step_equals_sequential_single_net_steps(trainer):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(M, B, 12)).astype(np.float32)
    y = rng.uniform(-0.8, 0.8, size=(M, B, H)).astype(np.float32)
    w = (rng.random((M, B)) < 0.7).astype(np.float32)
    opt = optax.adam(1e-2)  # the fixture's optimiser
    params = stacked_params()
    state = trainer.init(params)
    key = jax.random.key(1)
    for _ in range(3):
        state, _ = trainer.update(state, x, y, w, key)

    def ref_loss(p, xs, ys, ws):  # plain weighted MSE of one net, example by example
        preds = jnp.stack([apply_head(p, xs[i]) for i in range(B)])
        return jnp.sum(ws * (preds - ys) ** 2) / jnp.sum(ws)

    @jax.jit  # jit only to compile the plain single-net step once
    def ref_step(p, s, xs, ys, ws):
        u, s = opt.update(jax.grad(ref_loss)(p, xs, ys, ws), s, p)
        return optax.apply_updates(p, u), s

    for m in range(M):
        for h in range(H):
            p = net(params, m, h)
            s = opt.init(p)
            for _ in range(3):
                p, s = ref_step(p, s, x[m], y[m, :, h], w[m])
            got = net(state.params, m, h)
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(p), strict=True):
                np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-6)


def test_member_only_learns_from_its_own_samples(trainer):
    rng = np.random.default_rng(1)
    x = np.broadcast_to(rng.normal(size=(B, 12)), (M, B, 12)).astype(np.float32)
    y = rng.uniform(-0.5, 0.5, size=(B, H)).astype(np.float32)
    w = np.stack([np.arange(B) < B // 2, np.arange(B) >= B // 2]).astype(np.float32)
    state = trainer.init(stacked_params())
    y_garbage = np.broadcast_to(y, (M, B, H)).copy()
    y_garbage[0, B // 2:] = 0.9  # samples member 0 must not see
    y_garbage[1, :B // 2] = -0.9  # samples member 1 must not see
    clean, _ = trainer.update(state, x, np.broadcast_to(y, (M, B, H)), w, jax.random.key(0))
    dirty, _ = trainer.update(state, x, y_garbage, w, jax.random.key(0))
    for a, b in zip(jax.tree.leaves(clean.params), jax.tree.leaves(dirty.params), strict=True):
        np.testing.assert_array_equal(a, b)


def test_members_get_distinct_user_subsets_and_batches_respect_them():
    n_subjects = 9
    train, val = split_subjects(n_subjects, 2, jax.random.key(0))
    assert len(train) == 7 and len(val) == 2 and not set(train) & set(val)
    subjects = member_subjects(len(train), 6, 5 / 7, jax.random.key(1))
    assert subjects.shape == (6, 7) and (subjects.sum(axis=1) == 5).all()
    assert len({tuple(row) for row in subjects}) == 6  # no two members share their users
    sample_subject = np.repeat(train, [30, 41, 25, 50, 33, 29, 44])
    mask = member_sample_mask(sample_subject, train, subjects)
    order, count = shuffled_member_batches(mask, batch_size=32, key=jax.random.key(2))
    order, count = np.asarray(order), np.asarray(count)
    for m in range(6):
        seen = order[:, m, :].reshape(-1)[: count[m]]
        # exactly its own samples, each once per epoch
        assert sorted(seen.tolist()) == np.flatnonzero(mask[m]).tolist()
        own_users = set(train[subjects[m]].tolist())
        assert set(sample_subject[seen].tolist()) == own_users
    with pytest.raises(ValueError, match="not training subjects"):
        member_sample_mask(np.array([val[0]]), train, subjects)


def test_early_stopping_stops_and_restores_each_nets_best(trainer):
    assert PATIENCE == 2  # the loss sequence below is written for it
    state = trainer.init(stacked_params())
    # Validation losses per epoch for (member, head): member 0 improves until epoch 1 then
    # worsens; member 1 keeps improving.
    losses = [[3.0, 1.0], [2.0, 0.9], [2.5, 0.8], [2.6, 0.7], [2.7, 0.6]]

    def emulate_training(state, epoch):
        """Set every active net's params to the epoch number; frozen nets keep theirs."""
        active = np.asarray(state.active)

        def write(leaf):
            leaf = np.asarray(leaf).copy()
            leaf[active] = epoch
            return jnp.asarray(leaf)

        return state._replace(params=jax.tree.map(write, state.params))

    for epoch, (l0, l1) in enumerate(losses):
        state = emulate_training(state, epoch)
        val = jnp.array([[l0] * H, [l1] * H], jnp.float32)
        state = trainer.end_epoch(state, val)
    active = np.asarray(state.active)
    assert not active[0].any() and active[1].all()  # member 0 stopped after 2 bad epochs
    best0 = jax.tree.leaves(net(state.best_params, 0, 0))[0]
    best1 = jax.tree.leaves(net(state.best_params, 1, 0))[0]
    assert np.all(np.asarray(best0) == 1) and np.all(np.asarray(best1) == 4)
    np.testing.assert_allclose(np.asarray(state.best_loss)[:, 0], [2.0, 0.6])
    # A stopped member's params are frozen by update; the active one moves.
    x = np.ones((M, B, 12), np.float32)
    y = np.zeros((M, B, H), np.float32)
    state = state._replace(params=stacked_params(seed=5))
    after, _ = trainer.update(state, x, y, np.ones((M, B), np.float32), jax.random.key(0))
    before_leaf = jax.tree.leaves(state.params)[0]
    after_leaf = jax.tree.leaves(after.params)[0]
    np.testing.assert_array_equal(after_leaf[0], before_leaf[0])
    assert not np.array_equal(after_leaf[1], before_leaf[1])


def test_a_plateau_scales_that_nets_steps_and_no_other():
    """plateau=1, factor 0.5: the member that did not improve takes half a plain SGD step
    from the same point, the improving one a whole step (a plain-numpy difference)."""
    sgd = make_ensemble_trainer(apply_head, optax.sgd(0.1), patience=3, plateau=1,
                                plateau_factor=0.5)
    state = sgd.init(stacked_params())
    for l0, l1 in ((1.0, 1.0), (2.0, 0.5)):  # member 0 worsens at the 2nd epoch
        state = sgd.end_epoch(state, jnp.array([[l0] * H, [l1] * H], jnp.float32))
    np.testing.assert_allclose(np.asarray(state.step_scale), [[0.5] * H, [1.0] * H])
    assert np.asarray(state.active).all()  # reduced, not stopped
    rng = np.random.default_rng(0)
    x = rng.normal(size=(M, B, 12)).astype(np.float32)
    y = rng.normal(size=(M, B, H)).astype(np.float32)
    w, key = np.ones((M, B), np.float32), jax.random.key(1)
    reduced, _ = sgd.update(state, x, y, w, key)
    plain, _ = sgd.update(state._replace(step_scale=jnp.ones((M, H))), x, y, w, key)
    for r, p, o in zip(jax.tree.leaves(reduced.params), jax.tree.leaves(plain.params),
                       jax.tree.leaves(state.params), strict=True):
        r, p, o = (np.asarray(a, np.float64) for a in (r, p, o))
        np.testing.assert_allclose(r[0] - o[0], 0.5 * (p[0] - o[0]), atol=1e-6)
        np.testing.assert_allclose(r[1], p[1], atol=1e-7)
    assert not np.allclose(np.asarray(jax.tree.leaves(plain.params)[0])[0],
                           np.asarray(jax.tree.leaves(state.params)[0])[0])


def test_training_epochs_reduce_every_nets_validation_loss(trainer):
    rng = np.random.default_rng(3)
    x = rng.normal(size=(400, 12)).astype(np.float32)
    y = np.tanh(x[:, :H] * 0.5).astype(np.float32)
    mask = np.stack([np.arange(400) < 300, np.arange(400) >= 100])
    state = trainer.init(stacked_params())
    first = np.asarray(trainer.validation_loss(state.params, x[:64], y[:64]))
    key = jax.random.key(0)
    for _ in range(5):
        key, sub = jax.random.split(key)
        state, losses = trainer.train_epoch(state, jnp.asarray(x), jnp.asarray(y), mask, 32, sub)
        state = trainer.end_epoch(state, trainer.validation_loss(state.params, x[:64], y[:64]))
    assert losses.shape == (10, M, H)
    assert np.all(np.asarray(state.best_loss) < 0.6 * first)


def test_huber_loss_is_the_mse_below_its_threshold_and_linear_above(trainer):
    rng = np.random.default_rng(5)
    x = rng.normal(size=(M, B, 12)).astype(np.float32)
    y = rng.uniform(-0.8, 0.8, size=(M, B, H)).astype(np.float32)
    w = np.ones((M, B), np.float32)
    state = trainer.init(stacked_params())
    wide = make_ensemble_trainer(apply_head, optax.adam(1e-2), patience=PATIENCE,
                                 huber_delta=10.0)  # every residual below it: plain MSE
    for a, b in zip(jax.tree.leaves(trainer.update(state, x, y, w, jax.random.key(0))),
                    jax.tree.leaves(wide.update(wide.init(stacked_params()), x, y, w,
                                                jax.random.key(0))), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    narrow = make_ensemble_trainer(apply_head, optax.sgd(1.0), patience=PATIENCE,
                                   huber_delta=1e-3)
    _, loss = narrow.update(narrow.init(stacked_params()), x, y, w, jax.random.key(0))
    pred = jax.vmap(jax.vmap(lambda p, xs: jax.vmap(lambda xi: apply_head(p, xi))(xs),
                             in_axes=(0, None)))(stacked_params(), jnp.asarray(x))  # (M,H,B)
    r = np.abs(np.asarray(pred) - np.swapaxes(y, 1, 2))
    assert r.min() > 1e-3  # all residuals in the linear part: loss = mean(d (2|r| - d))
    np.testing.assert_allclose(loss, np.mean(1e-3 * (2 * r - 1e-3), axis=-1), rtol=1e-4)


def test_multi_output_stacked_step_equals_sequential_member_steps():
    """The default design's trainer: one net per member, all K targets, mean MSE over K."""
    from functools import partial

    from jexo.models.ensemble import fem_ensemble_init
    from jexo.models.fem import FEMConfig
    from jexo.models.fem_conv import conv_fem_apply

    cfg = FEMConfig(arch="conv", conv_widths=(4, 3), conv_kernel=3, conv_dilations=(1, 2),
                    dense=5, noise_std=0.0)
    apply = partial(conv_fem_apply, cfg=cfg)
    opt = optax.adam(1e-2)
    trainer = make_ensemble_trainer(apply, opt, patience=2, multi_output=True, targets=12)
    rng = np.random.default_rng(4)
    x = rng.normal(size=(M, B, 30, 15)).astype(np.float32)
    y = rng.uniform(-0.8, 0.8, size=(M, B, 12)).astype(np.float32)
    w = (rng.random((M, B)) < 0.7).astype(np.float32)
    params = fem_ensemble_init(jax.random.key(0), cfg, M)
    state = trainer.init(params)
    assert state.active.shape == (M, 1) and state.best_columns.shape == (M, 12)
    for _ in range(3):
        state, loss = trainer.update(state, x, y, w, jax.random.key(1))
    assert loss.shape == (M, 1)

    def ref_loss(p, xs, ys, ws):  # window by window, mean over the 12 targets
        preds = jnp.stack([apply(p, xs[i]) for i in range(B)])
        return jnp.sum(ws * jnp.mean((preds - ys) ** 2, axis=1)) / jnp.sum(ws)

    ref_step = jax.jit(lambda p, s, xs, ys, ws: (lambda g: (
        optax.apply_updates(p, opt.update(g, s, p)[0]), opt.update(g, s, p)[1]))(
        jax.grad(ref_loss)(p, xs, ys, ws)))
    for m in range(M):
        p = jax.tree.map(lambda a, m=m: a[m], params)
        s = opt.init(p)
        for _ in range(3):
            p, s = ref_step(p, s, x[m], y[m], w[m])
        got = jax.tree.map(lambda a, m=m: a[m], state.params)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(p), strict=True):
            np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-6)
    # Early stopping judges a member on its mean over the columns, keeps the columns.
    val = jnp.asarray(np.linspace(0.1, 0.9, M * 12).reshape(M, 12), jnp.float32)
    after = trainer.end_epoch(state, val)
    np.testing.assert_allclose(np.asarray(after.best_loss)[:, 0], np.asarray(val).mean(1),
                               rtol=1e-6)
    np.testing.assert_allclose(after.best_columns, val)


def test_training_on_a_tiny_cohort_reduces_the_feature_error_of_both_designs():
    """Toy gait of 4 subjects: the FEM stage, as ``train_controller`` runs it, brings the
    validation users' feature error well below the untrained ensemble's, for the default
    design (multi-output conv) and the paper's (72-style bi-LSTM heads, batched layout)."""
    from functools import partial

    from jexo.models.ensemble import fem_ensemble_apply, fem_ensemble_init
    from jexo.models.fem import FEMConfig, fem_apply
    from jexo.models.fem_batched import fem_members_apply_noisy
    from jexo.models.fem_conv import conv_fem_apply
    from jexo.models.normalization import fit_channel_normalizer, fit_range_scaler
    from jexo.names import FEATURES
    from jexo.train.config import OptimConfig, preset
    from jexo.train.fit import _train_stage

    data = toy_dataset(n_subjects=4, seconds=20.0)
    train, val = data.subject < 2, data.subject >= 2
    norm = fit_channel_normalizer(data.windows[train])
    scale = fit_range_scaler(data.features[train], FEATURES)
    x, y = (np.asarray(norm.normalize(data.windows)), np.asarray(scale.normalize(data.features)))
    mask = np.stack([data.subject[train] == 0, data.subject[train] == 1])
    for cfg in (preset("tiny").fem, FEMConfig(hidden=4, dense=8)):
        conv = cfg.arch == "conv"
        init = fem_ensemble_init(jax.random.key(0), cfg, 2, len(FEATURES))
        params, _ = _train_stage(
            "FEM", FEATURES, partial(conv_fem_apply if conv else fem_apply, cfg=cfg), init,
            OptimConfig(learning_rate=1e-2, batch_size=64, max_epochs=8, patience=8,
                        max_steps_per_epoch=6), x[train], y[train], mask, x[val], y[val],
            jax.random.key(1), progress=False, log=[], multi_output=conv,
            members_apply=None if conv else partial(fem_members_apply_noisy,
                                                    noise_std=cfg.noise_std))
        predict = jax.jit(jax.vmap(lambda p, w, c=cfg: fem_ensemble_apply(p, w, c).mean(0),
                                   in_axes=(None, 0)))
        before, after = (np.mean(np.abs(predict(p, x[val]) - y[val])) for p in (init, params))
        assert after < 0.5 * before, (cfg.arch, before, after)


def test_augmentation_interpolates_between_conditions_only():
    rng = np.random.default_rng(4)
    n = 200
    phase = rng.uniform(0, 2 * np.pi, n)
    feats = rng.normal(size=(n, 12)) * 0.3
    for c, s in ((0, 1), (6, 7)):
        feats[:, c], feats[:, s] = np.cos(phase), np.sin(phase)
    kin = rng.normal(size=(n, 8))
    cond = np.where(np.arange(n) < 120, "level", "stairs_up")
    cfg = AugmentConfig(ratio=0.5, neighbours=4)
    new_f, new_k, anchor, partner = interpolate_pairs(feats, kin, cond, cfg, jax.random.key(0))
    assert np.all(cond[anchor] != cond[partner])
    assert new_f.shape == (100, 12) and new_k.shape == (100, 8)
    np.testing.assert_allclose(np.hypot(new_f[:, 0], new_f[:, 1]), 1.0, rtol=1e-9)
    # Every new kinematics row lies on a segment between a level and a stairs sample.
    level, stairs = kin[:120], kin[120:]
    for row in new_k[:20]:
        best = np.inf
        for a in level:
            d = stairs - a  # segment a -> b for all b
            t = np.clip(((row - a) * d).sum(1) / (d * d).sum(1), 0, 1)
            best = min(best, np.min(np.linalg.norm(a + t[:, None] * d - row, axis=1)))
        assert best < 1e-9
    off = interpolate_pairs(feats, kin, cond, AugmentConfig(enabled=False), jax.random.key(0))
    assert off.features.shape == (0, 12)


# --- end to end: tiny train -> save -> load -> evaluate ------------------------------------


def toy_dataset(n_subjects=5, seconds=12.0, seed=0):
    """A small gait-like dataset: phase-locked joint angles whose size follows the features."""
    from jexo.data.dataset import Dataset
    from jexo.names import TRIAL_CONDITIONS

    rng = np.random.default_rng(seed)
    parts = {k: [] for k in ("windows", "features", "kinematics", "time", "subject",
                             "condition", "controller", "trial")}
    trials = []
    t = np.arange(int(seconds * 100)) / 100.0
    for s in range(n_subjects):
        for cond in ("level", "stairs_up"):
            stairs = cond == "stairs_up"
            cadence = 0.8 + 0.05 * s + rng.uniform(-0.02, 0.02)  # strides/s
            length = (0.28 if stairs else 0.5 + 0.03 * s)
            height, clearance = (0.17, 0.22) if stairs else (0.0, 0.08 + 0.005 * s)
            phase_l = np.mod(cadence * t, 1.0)
            phase_r = np.mod(phase_l + 0.5, 1.0)
            ang = lambda p, a, o: a * np.sin(2 * np.pi * p) + o  # noqa: E731
            hip = [ang(p, 0.4 * length + height, 0.2 + height) for p in (phase_l, phase_r)]
            knee = [ang(p + 0.2, 0.3 + clearance, 0.5 + clearance) for p in (phase_l, phase_r)]
            angles = np.stack([hip[0], hip[1], knee[0], knee[1]], axis=1)
            vel = np.gradient(angles, t, axis=0)
            trunk = 0.05 + 0.1 * stairs + 0.01 * rng.normal(size=(len(t), 1))
            torques = 0.5 * rng.normal(size=(len(t), 4))
            foot = np.stack([hip[0] - hip[1], knee[1] - knee[0]], axis=1)
            channels = np.concatenate([angles, vel, trunk, torques, foot], axis=1)
            per_leg = []
            for p in (phase_l, phase_r):
                per_leg += [np.cos(2 * np.pi * p), np.sin(2 * np.pi * p)]
                per_leg += [np.full_like(t, v) for v in (height, length, clearance,
                                                        length * cadence)]
            features = np.stack(per_leg, axis=1)  # FEATURES order: l then r
            kinematics = np.concatenate([angles, vel], axis=1)
            ends = np.arange(29, len(t), 5)
            parts["windows"].append(np.stack([channels[e - 29:e + 1] for e in ends]))
            parts["features"].append(features[ends])
            parts["kinematics"].append(kinematics[ends])
            parts["time"].append(t[ends])
            n = len(ends)
            parts["subject"].append(np.full(n, s))
            parts["condition"].append(np.full(n, TRIAL_CONDITIONS.index(cond)))
            parts["controller"].append(np.zeros(n))
            parts["trial"].append(np.full(n, len(trials)))
            trials.append(f"s{s}_{cond}")
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    for k in ("windows", "features", "kinematics"):
        arrays[k] = arrays[k].astype(np.float32)
    for k in ("subject", "condition", "controller", "trial"):
        arrays[k] = arrays[k].astype(np.int32)
    return Dataset(**arrays, subjects=tuple(f"S{s:02d}" for s in range(n_subjects)),
                   trials=tuple(trials))


def test_tiny_train_save_evaluate_end_to_end(tmp_path):
    from jexo.cli import main
    from jexo.evaluate import evaluate, format_table
    from jexo.models.artefact import load_artefact, save_artefact
    from jexo.train.config import preset
    from jexo.train.fit import train_controller

    data = toy_dataset()
    config = preset("tiny")
    log_path = tmp_path / "log.jsonl"
    params, meta, report = train_controller(data, config, progress=False, log_path=log_path)

    # Split and subsets: validation users are never a member's training users.
    val = set(report["validation_subjects"])
    assert len(val) == 2 and len(report["train_subjects"]) == 3
    for users in report["member_subjects"]:
        assert set(users) <= set(report["train_subjects"]) and not set(users) & val
    assert len({tuple(u) for u in report["member_subjects"]}) == config.members
    lines = log_path.read_text().splitlines()
    assert len(lines) == report["fem"]["epochs"] + report["cpm"]["epochs"]
    assert report["cpm"]["augmented_samples"] > 0
    sigma_max = np.asarray(params.sigma_max)
    assert sigma_max.shape == (8,) and np.all(sigma_max > 0)
    # The calibrated FEM Gaussian holds ~95 % of the validation features in 2 sigma.
    from jexo.evaluate import predict_feature_gaussian
    from jexo.propagate.step import StepConfig
    assert np.all(np.asarray(params.feature_sigma_scale) > 0)
    assert np.all(np.asarray(params.output_sigma_scale) > 0)
    val_rows = data.subject_rows(val)
    gauss = predict_feature_gaussian(params, data.windows[val_rows],
                                     StepConfig(fem=config.fem, cpm=config.cpm))
    inside = np.abs(data.features[val_rows] - gauss["mu_f"]) <= 2 * gauss["sigma_f"]
    assert abs(inside.mean() - 0.954) < 0.03

    run_dir = tmp_path / "run"
    save_artefact(run_dir, params, meta)
    restored, _ = load_artefact(run_dir)
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(a, b)

    held_out = toy_dataset(n_subjects=2, seed=7)
    n = config.sigma_max_samples  # the step config of sigma_max: no new compilation
    from_dir = evaluate(run_dir, held_out, n_samples=n, max_windows=200)
    in_memory = evaluate((params, meta), held_out, n_samples=n, max_windows=200,
                         plots=tmp_path / "plots")
    assert from_dir["fem_mae"] == in_memory["fem_mae"]
    assert set(from_dir["fem_mae"]) == {f"{k}_{s}" for s in "lr" for k in (
        "step_height", "step_length", "step_clearance", "step_velocity")}
    assert set(from_dir["cpm_r2"]) == {*OUTPUTS, "overall"}
    for part in ("fem", "cpm"):
        cal = from_dir["calibration"][part]
        assert 0.0 <= cal["coverage_1sigma"] <= cal["coverage_2sigma"] <= 1.0
    assert from_dir["paper"]["fem_mae"]["step_length_l"] == 0.026
    assert all((tmp_path / "plots" / name).is_file()
               for name in ("features_over_time.png", "joints_over_cycle.png"))
    assert "FEM MAE step_height_l" in format_table(from_dir)

    # The CLI refuses to overwrite a trained controller unless told to.
    assert main(["train", "--data", str(tmp_path), "--out", str(run_dir)]) == 2
