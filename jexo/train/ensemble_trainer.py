"""Train a stacked ensemble (members x heads) in one jitted step, with per-net early stopping.

Generic: it knows nothing of LSTMs or MLPs. It takes a head's ``apply(params, x, *, key,
train)`` for ONE example and ONE net, and parameters whose leaves carry leading axes
``(member, head)``. Every net has its own optimiser state (optax, vmapped), so a stacked
step is exactly the sequential steps of the single nets (a test checks it).

All heads of one member see the same inputs (the FEM's 12 heads share a window, the CPM's
8 heads share the features) and their own target column. Members see different samples:
each draws its batches from its own users only (``sample_mask``), with fixed shapes.

Early stopping (Keras ``EarlyStopping(restore_best_weights=True)``, applied per net):
after each epoch the validation loss of every net is compared with its best; the best
parameters are kept in the state with ``jnp.where``; a net that has not improved for
``patience`` epochs is frozen (params and optimiser state stop changing). Training ends
when every net has stopped or the epoch budget is spent; the result is ``best_params``.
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
    since_best: jax.Array  # (M, H) int32, epochs without improvement
    active: jax.Array  # (M, H) bool, still training
    epoch: jax.Array  # () int32, epochs completed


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
                          eval_chunk: int = 1024) -> EnsembleTrainer:
    """Build the trainer for one kind of head.

    Args:
        apply_fn: ``apply(params, x, *, key, train) -> scalar`` for one example and one net.
        optimizer: an optax transformation, applied independently to every net.
        patience: epochs without validation improvement before a net stops.
        min_delta: an improvement must lower the validation loss by more than this.
        penalty_fn: optional regulariser of one net's params added to its loss (the CPM's
            L2 kernel penalty).
        eval_chunk: examples per chunk when computing validation losses.

    Returns:
        An :class:`EnsembleTrainer`; ``update`` and ``train_epoch`` are jitted.
    """
    vv = lambda f, **kw: jax.vmap(jax.vmap(f, **kw), **kw)  # noqa: E731  (member, head)

    def init(params: PyTree) -> EnsembleTrainState:
        leaf = jax.tree.leaves(params)[0]
        shape = leaf.shape[:2]
        return EnsembleTrainState(
            params=params,
            opt_state=vv(optimizer.init)(params),
            best_params=params,
            best_loss=jnp.full(shape, jnp.inf, jnp.float32),
            since_best=jnp.zeros(shape, jnp.int32),
            active=jnp.ones(shape, bool),
            epoch=jnp.zeros((), jnp.int32),
        )

    def net_loss(params, x, y, w, key):
        """Weighted MSE of one net on one batch: x (B, ...), y (B,), w (B,)."""
        keys = jax.random.split(key, y.shape[0])
        pred = jax.vmap(lambda xi, ki: apply_fn(params, xi, key=ki, train=True))(x, keys)
        mse = jnp.sum(w * (pred - y) ** 2) / jnp.maximum(jnp.sum(w), 1.0)
        return mse + (penalty_fn(params) if penalty_fn is not None else 0.0)

    def net_step(params, opt_state, x, y, w, key):
        loss, grads = jax.value_and_grad(net_loss)(params, x, y, w, key)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    # heads share x and w; members have their own x, y, w.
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
        return state._replace(
            params=_where_net(state.active, params, state.params),
            opt_state=_where_net(state.active, opt_state, state.opt_state),
        ), loss

    net_predict = lambda p, x: apply_fn(p, x, key=None, train=False)  # noqa: E731
    predict_chunk = jax.vmap(jax.vmap(jax.vmap(net_predict, in_axes=(None, 0)),
                                      in_axes=(0, None)), in_axes=(0, None))

    @jax.jit
    def _sq_error_sum(params, x, y, w):
        """Sum over examples of w * (pred - y)^2 per net, scanning chunks: (M, H)."""

        def body(acc, chunk):
            xc, yc, wc = chunk
            pred = predict_chunk(params, xc)  # (M, H, chunk)
            return acc + jnp.sum(wc * (pred - yc.T[None]) ** 2, axis=-1), None

        leaf = jax.tree.leaves(params)[0]
        acc0 = jnp.zeros(leaf.shape[:2], jnp.float32)
        return jax.lax.scan(body, acc0, (x, y, w))[0]

    def validation_loss(params: PyTree, x: np.ndarray, y: np.ndarray) -> jax.Array:
        """Mean squared error of every net on shared validation data: (M, H).

        ``x`` is ``(n, ...)``, ``y`` is ``(n, H)``; the penalty is not included.
        """
        n = x.shape[0]
        chunk = min(eval_chunk, n)
        pad = (-n) % chunk
        w = np.concatenate([np.ones(n, np.float32), np.zeros(pad, np.float32)])
        xp = np.concatenate([x, np.zeros((pad, *x.shape[1:]), x.dtype)])
        yp = np.concatenate([y, np.zeros((pad, *y.shape[1:]), y.dtype)])
        split = lambda a: a.reshape(-1, chunk, *a.shape[1:])  # noqa: E731
        return _sq_error_sum(params, split(xp), split(yp), split(w)) / n

    def end_epoch(state: EnsembleTrainState, val_loss: jax.Array) -> EnsembleTrainState:
        """Early stopping bookkeeping for every net after one epoch (jnp.where, no ``if``)."""
        improved = state.active & (val_loss < state.best_loss - min_delta)
        since_best = jnp.where(improved, 0, state.since_best + state.active.astype(jnp.int32))
        return state._replace(
            best_params=_where_net(improved, state.params, state.best_params),
            best_loss=jnp.where(improved, val_loss, state.best_loss),
            since_best=since_best,
            active=state.active & (since_best < patience),
            epoch=state.epoch + 1,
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
