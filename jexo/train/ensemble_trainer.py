"""Train a stacked ensemble (members x heads) in one jitted step, with per-net early stopping.

Generic: it knows nothing of LSTMs or MLPs. It takes a head's ``apply(params, x, *, key,
train)`` for ONE example and ONE net, and parameters whose leaves carry leading axes
``(member, head)``. Every net has its own optimiser state (optax, vmapped), so a stacked
step is exactly the sequential steps of the single nets (a test checks it).

All heads of one member see the same inputs (the FEM's 12 heads share a window, the CPM's
8 heads share the features) and their own target column. Members see different samples:
each draws its batches from its own users only (``sample_mask``), with fixed shapes.

Multi-output nets (``multi_output=True``, the default FEM design): one net per member whose
apply returns all K targets ``(K,)``; leaves carry one leading axis (member). The loss is the
mean MSE over the K targets; a "net" is then a member, and the per-net arrays below have
shape ``(M, 1)`` so the rest of the code reads them like ``(M, H)``.

Early stopping (Keras ``EarlyStopping(restore_best_weights=True)``, applied per net):
after each epoch the validation loss of every net is compared with its best; the best
parameters are kept in the state with ``jnp.where``; a net that has not improved for
``patience`` epochs is frozen (params and optimiser state stop changing). Training ends
when every net has stopped or the epoch budget is spent; the result is ``best_params``.

Learning rate on a plateau (Keras ``ReduceLROnPlateau``, per net, optional): every
``plateau`` epochs without improvement a net's step is multiplied by ``plateau_factor``,
so it settles into its minimum before ``patience`` stops it; training then ends on the
validation users, not on an epoch cap or a schedule's end.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

PyTree = Any
ApplyFn = Callable[..., jax.Array]  # apply(params, x, *, key, train) -> scalar


class EnsembleTrainState(NamedTuple):
    """Everything that changes during training; leaves of params have axes (member, head)."""

    params: PyTree
    opt_state: PyTree
    best_params: PyTree
    best_loss: jax.Array  # (M, H) best validation loss so far
    best_columns: jax.Array  # (M, K) validation loss per target column at each net's best
    since_best: jax.Array  # (M, H) int32, epochs without improvement
    active: jax.Array  # (M, H) bool, still training
    epoch: jax.Array  # () int32, epochs completed
    step_scale: jax.Array  # (M, H) float32, the plateau reductions' factor on each net's step


class EnsembleTrainer(NamedTuple):
    """optax-style pair of pure functions plus the epoch-level pieces built on them."""

    init: Callable[[PyTree], EnsembleTrainState]
    update: Callable[..., tuple[EnsembleTrainState, jax.Array]]
    validation_loss: Callable[..., jax.Array]
    end_epoch: Callable[[EnsembleTrainState, jax.Array], EnsembleTrainState]
    train_epoch: Callable[..., tuple[EnsembleTrainState, jax.Array]]


def _where_net(active: jax.Array, new: PyTree, old: PyTree) -> PyTree:
    """Per-net select between two stacked pytrees; ``active`` is (M, H)."""

    def pick(a, b):
        mask = active.reshape(active.shape + (1,) * (a.ndim - active.ndim))
        return jnp.where(mask, a, b)

    return jax.tree.map(pick, new, old)


def make_ensemble_trainer(apply_fn: ApplyFn, optimizer: optax.GradientTransformation, *,
                          patience: int, min_delta: float = 0.0,
                          penalty_fn: Callable[[PyTree], jax.Array] | None = None,
                          eval_chunk: int = 1024, multi_output: bool = False,
                          targets: int | None = None,
                          members_apply: Callable[..., jax.Array] | None = None,
                          huber_delta: float | None = None, plateau: int | None = None,
                          plateau_factor: float = 0.3) -> EnsembleTrainer:
    """Build the trainer for one kind of head.

    Args:
        apply_fn: ``apply(params, x, *, key, train) -> scalar`` for one example and one net.
        optimizer: an optax transformation, applied independently to every net.
        patience: epochs without validation improvement before a net stops.
        min_delta: an improvement must lower the validation loss by more than this.
        penalty_fn: optional regulariser of one net's params added to its loss (the CPM's
            L2 kernel penalty).
        eval_chunk: examples per chunk when computing validation losses.
        multi_output: nets return all ``targets`` outputs ``(K,)``; leaves have one leading
            axis (member) instead of (member, head).
        targets: K, the number of target columns (needed with ``multi_output``).
        members_apply: optional ``members_apply(params, x (M, B, ...), *, key) -> (M, H, B)``,
            every net of the stack on its member's batch in one call, with training noise
            (per-head nets only). The step then differentiates the sum of the per-net losses
            once (each net's gradient, as nets share nothing) instead of vmapping a per-net
            step: the batched layout of ``jexo.models.fem_batched``.
        huber_delta: train on the Huber loss with this threshold (normalised units)
            instead of the MSE; validation losses (early stopping) stay MSE.
        plateau: every this many epochs without improvement, a net's steps are scaled by
            ``plateau_factor`` (None: never).

    Returns:
        An :class:`EnsembleTrainer`; ``update`` and ``train_epoch`` are jitted.
    """
    if multi_output and targets is None:
        raise ValueError("make_ensemble_trainer(multi_output=True) needs targets")
    if multi_output:
        vv = lambda f, **kw: jax.vmap(f, **kw)  # noqa: E731  (member)
    else:
        vv = lambda f, **kw: jax.vmap(jax.vmap(f, **kw), **kw)  # noqa: E731  (member, head)

    def residual_loss(r: jax.Array) -> jax.Array:
        """Squared error, or 2 x Huber (equal to it below the threshold)."""
        if huber_delta is None:
            return r ** 2
        a = jnp.abs(r)
        return jnp.where(a <= huber_delta, r ** 2, huber_delta * (2 * a - huber_delta))

    def where_net(active: jax.Array, new: PyTree, old: PyTree) -> PyTree:
        """Per-net select; a multi-output net's leaves have the member axis only."""
        return _where_net(active[:, 0] if multi_output else active, new, old)

    def net_shape(params: PyTree) -> tuple[int, int]:
        leaf = jax.tree.leaves(params)[0]
        return (leaf.shape[0], 1) if multi_output else leaf.shape[:2]

    def init(params: PyTree) -> EnsembleTrainState:
        shape = net_shape(params)
        columns = (shape[0], targets) if multi_output else shape
        return EnsembleTrainState(
            params=params,
            opt_state=vv(optimizer.init)(params),
            best_params=params,
            best_loss=jnp.full(shape, jnp.inf, jnp.float32),
            best_columns=jnp.full(columns, jnp.inf, jnp.float32),
            since_best=jnp.zeros(shape, jnp.int32),
            active=jnp.ones(shape, bool),
            epoch=jnp.zeros((), jnp.int32),
            step_scale=jnp.ones(shape, jnp.float32),
        )

    def net_loss(params, x, y, w, key):
        """Weighted MSE of one net on one batch: x (B, ...), y (B,) or (B, K), w (B,)."""
        keys = jax.random.split(key, y.shape[0])
        pred = jax.vmap(lambda xi, ki: apply_fn(params, xi, key=ki, train=True))(x, keys)
        sq = residual_loss(pred - y)
        sq = jnp.mean(sq, axis=-1) if multi_output else sq
        mse = jnp.sum(w * sq) / jnp.maximum(jnp.sum(w), 1.0)
        return mse + (penalty_fn(params) if penalty_fn is not None else 0.0)

    def net_step(params, opt_state, x, y, w, key):
        loss, grads = jax.value_and_grad(net_loss)(params, x, y, w, key)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    # heads share x and w; members have their own x, y, w.
    def batched_loss(params, x, y, w, key):
        pred = members_apply(params, x, key=key)  # (M, H, B)
        sq = residual_loss(pred - jnp.swapaxes(y, 1, 2))
        per_net = jnp.sum(w[:, None, :] * sq, -1) / jnp.maximum(jnp.sum(w, -1), 1.0)[:, None]
        if penalty_fn is not None:
            per_net = per_net + vv(penalty_fn)(params)
        return jnp.sum(per_net), per_net

    if members_apply is not None:
        if multi_output:
            raise ValueError("members_apply is for per-head nets, not multi_output ones")

        def stacked_step(params, opt_state, x, y, w, keys):
            grads, loss = jax.grad(batched_loss, has_aux=True)(params, x, y, w, keys[0, 0])
            updates, opt_state = vv(optimizer.update)(grads, opt_state, params)
            return optax.apply_updates(params, updates), opt_state, loss
    elif multi_output:
        def stacked_step(params, opt_state, x, y, w, keys):
            params, opt_state, loss = jax.vmap(net_step)(params, opt_state, x, y, w, keys[:, 0])
            return params, opt_state, loss[:, None]
    else:
        heads_step = jax.vmap(net_step, in_axes=(0, 0, None, 1, None, 0))
        stacked_step = jax.vmap(heads_step, in_axes=(0, 0, 0, 0, 0, 0))

    def update(state: EnsembleTrainState, x: jax.Array, y: jax.Array, w: jax.Array,
               key: jax.Array) -> tuple[EnsembleTrainState, jax.Array]:
        """One optimiser step of every active net.

        Args:
            x: ``(M, B, ...)`` inputs per member; y: ``(M, B, H)`` targets; w: ``(M, B)``
                sample weights (0 for padding); key: a PRNG key (noise, dropout).

        Returns:
            The new state and the training loss ``(M, H)``.
        """
        m, h = state.active.shape
        keys = jax.random.split(key, m * h).reshape(m, h)
        params, opt_state, loss = stacked_step(state.params, state.opt_state, x, y, w, keys)
        # A reduced net takes step_scale of its optimiser's step (Adam's moments do not
        # depend on the rate, so this is the rate times step_scale).
        scale = state.step_scale[:, 0] if multi_output else state.step_scale
        params = jax.tree.map(
            lambda new, old: old + scale.reshape(scale.shape + (1,) * (new.ndim - scale.ndim))
            * (new - old), params, state.params)
        return state._replace(
            params=where_net(state.active, params, state.params),
            opt_state=where_net(state.active, opt_state, state.opt_state),
        ), loss

    net_predict = lambda p, x: apply_fn(p, x, key=None, train=False)  # noqa: E731
    if multi_output:  # (M, chunk, K) -> (M, K, chunk)
        predict_chunk = lambda p, xc: jnp.swapaxes(  # noqa: E731
            jax.vmap(jax.vmap(net_predict, in_axes=(None, 0)), in_axes=(0, None))(p, xc), 1, 2)
    else:
        predict_chunk = jax.vmap(jax.vmap(jax.vmap(net_predict, in_axes=(None, 0)),
                                          in_axes=(0, None)), in_axes=(0, None))

    @jax.jit
    def _sq_error_sum(params, x, y, w):
        """Sum over examples of w * (pred - y)^2 per net and column, scanning chunks: (M, K)."""

        def body(acc, chunk):
            xc, yc, wc = chunk
            pred = predict_chunk(params, xc)  # (M, K, chunk)
            return acc + jnp.sum(wc * (pred - yc.T[None]) ** 2, axis=-1), None

        acc0 = jnp.zeros((net_shape(params)[0], y.shape[-1]), jnp.float32)
        return jax.lax.scan(body, acc0, (x, y, w))[0]

    def validation_loss(params: PyTree, x: np.ndarray, y: np.ndarray) -> jax.Array:
        """Mean squared error of every net and target column on shared validation data.

        ``x`` is ``(n, ...)``, ``y`` is ``(n, K)``; returns ``(M, K)`` (K = H for per-head
        nets); the penalty is not included.
        """
        n = x.shape[0]
        chunk = min(eval_chunk, n)
        pad = (-n) % chunk
        w = np.concatenate([np.ones(n, np.float32), np.zeros(pad, np.float32)])
        xp = np.concatenate([x, np.zeros((pad, *x.shape[1:]), x.dtype)])
        yp = np.concatenate([y, np.zeros((pad, *y.shape[1:]), y.dtype)])
        split = lambda a: a.reshape(-1, chunk, *a.shape[1:])  # noqa: E731
        return _sq_error_sum(params, split(xp), split(yp), split(w)) / n

    def end_epoch(state: EnsembleTrainState, val_columns: jax.Array) -> EnsembleTrainState:
        """Early stopping bookkeeping for every net after one epoch (jnp.where, no ``if``).

        ``val_columns`` is :func:`validation_loss`'s ``(M, K)``; a multi-output net is
        judged on its mean over the K columns.
        """
        val_loss = jnp.mean(val_columns, axis=1, keepdims=True) if multi_output \
            else val_columns
        improved = state.active & (val_loss < state.best_loss - min_delta)
        improved_rows = jnp.broadcast_to(improved, val_columns.shape)
        since_best = jnp.where(improved, 0, state.since_best + state.active.astype(jnp.int32))
        step_scale = state.step_scale
        if plateau is not None:
            reduce = state.active & ~improved & (since_best % plateau == 0)
            step_scale = jnp.where(reduce, step_scale * plateau_factor, step_scale)
        return state._replace(
            best_params=where_net(improved, state.params, state.best_params),
            best_loss=jnp.where(improved, val_loss, state.best_loss),
            best_columns=jnp.where(improved_rows, val_columns, state.best_columns),
            since_best=since_best,
            active=state.active & (since_best < patience),
            epoch=state.epoch + 1,
            step_scale=step_scale,
        )

    @jax.jit
    def _train_epoch(state, x, y, member_order, member_count, key):
        steps, m, b = member_order.shape
        positions = jnp.arange(b)[None, :]

        def body(state, inputs):
            step_index, idx, step_key = inputs
            w = ((step_index * b + positions) < member_count[:, None]).astype(jnp.float32)
            state, loss = update(state, x[idx], y[idx], w, step_key)
            return state, loss

        keys = jax.random.split(key, steps)
        state, losses = jax.lax.scan(body, state, (jnp.arange(steps), member_order, keys))
        return state, losses

    def train_epoch(state: EnsembleTrainState, x: jax.Array, y: jax.Array,
                    sample_mask: np.ndarray, batch_size: int, key: jax.Array,
                    max_steps: int | None = None) -> tuple[EnsembleTrainState, jax.Array]:
        """One epoch: each member walks through a fresh shuffle of its own samples.

        Args:
            x: ``(n, ...)`` inputs and y: ``(n, H)`` targets of all training samples.
            sample_mask: ``(M, n)`` bool, the samples each member may see.
            batch_size: examples per member per step.
            key: shuffling, noise and dropout.
            max_steps: optional cap on steps per epoch (then an epoch is a random part of
                each member's data; used by the small CPU presets).

        Returns:
            The state after the epoch and the weighted training loss per step ``(steps, M, H)``.
        """
        order_key, step_key = jax.random.split(key)
        member_order, member_count = shuffled_member_batches(sample_mask, batch_size,
                                                             order_key, max_steps)
        return _train_epoch(state, x, y, member_order, member_count, step_key)

    return EnsembleTrainer(init=init, update=jax.jit(update), validation_loss=validation_loss,
                           end_epoch=jax.jit(end_epoch), train_epoch=train_epoch)


def shuffled_member_batches(sample_mask: np.ndarray, batch_size: int, key: jax.Array,
                            max_steps: int | None = None) -> tuple[jax.Array, jax.Array]:
    """Per-member shuffled sample indices with fixed shapes.

    Returns:
        ``order (steps, M, batch_size)`` int32 indices and ``count (M,)``: positions
        ``step * batch_size + j >= count[m]`` are padding (weight 0) for member m.
    """
    counts = np.asarray(sample_mask).sum(axis=1)
    steps = max(1, -(-int(counts.max()) // batch_size))
    if max_steps is not None:
        steps = min(steps, max_steps)
    order = _shuffled_order(jnp.asarray(sample_mask), key, steps, batch_size)
    return order, jnp.minimum(jnp.asarray(counts, jnp.int32), steps * batch_size)


@partial(jax.jit, static_argnums=(2, 3))
def _shuffled_order(mask: jax.Array, key: jax.Array, steps: int, batch_size: int) -> jax.Array:
    m, n = mask.shape
    # Random keys in [0, 1) for the member's samples, 2 for the others: sorting puts the
    # member's samples first, in random order.
    u = jax.random.uniform(key, (m, n))
    order = jnp.argsort(jnp.where(mask, u, 2.0), axis=1).astype(jnp.int32)
    total = steps * batch_size
    if total > n:
        order = jnp.tile(order, (1, -(-total // n)))
    return order[:, :total].reshape(m, steps, batch_size).transpose(1, 0, 2)
