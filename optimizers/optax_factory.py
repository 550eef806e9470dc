"""optax optimisers chosen by name, over flat parameter vectors, optionally normalised per layer.

Every optimiser is wrapped in ``optax.inject_hyperparams`` so that its learning rate is a leaf of its
state: a new ``lr`` is written into the state before each step (``set_learning_rate``) and the moments
(Adam's μ and ν, RMSProp's and AdaGrad's accumulators) carry on untouched.

``optax.fromage`` scales each pytree *leaf* by ‖θ_leaf‖/‖g_leaf‖. On a flat vector that is one global
normalisation. The paper's code normalises each layer, weights and bias together; ``ParamGroups`` (for
example ``layer_groups(param_shapes)``) splits the flat vector into one leaf per layer before optax sees
it, so Fromage normalises per layer. Per layer rather than per leaf also matters because biases often
start at zero: alone, a zero bias has trust ratio ‖b‖/‖g_b‖ ≈ 0 and Fromage would never move it.
Element-wise optimisers (SGD, Adam, RMSProp, AdaGrad) give the same steps with or without groups.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax

from optimizers.hyperparameters import OPTIMIZER_NAMES, require_optimizer

OPTIMIZER_FACTORIES: dict[str, Callable[..., optax.GradientTransformation]] = {
    "sgd": optax.sgd,
    "adam": optax.adam,
    "rmsprop": optax.rmsprop,
    "adagrad": optax.adagrad,
    "fromage": optax.fromage,
}
assert tuple(OPTIMIZER_FACTORIES) == OPTIMIZER_NAMES


@dataclass(frozen=True)
class ParamGroups:
    """A partition of the flat indices 0..n−1: ``labels[i]`` is the group (layer) of coordinate i.

    Group ids are 0..G−1, each used at least once. Hashable (the hash is computed once), so that it can be
    a static argument of ``jax.jit``.
    """

    labels: tuple[int, ...]

    def __post_init__(self) -> None:
        used = sorted(set(self.labels))
        if not used or used != list(range(len(used))):
            raise ValueError(
                f"param_groups labels use ids {used[:10]}...: must be 0..G-1 with every id used at least once"
            )

    @property
    def size(self) -> int:
        return len(self.labels)

    @functools.cached_property
    def indices(self) -> tuple[np.ndarray, ...]:
        """Flat indices of each group, in group order."""
        labels = np.asarray(self.labels)
        return tuple(np.flatnonzero(labels == group) for group in range(labels.max() + 1))

    @functools.cached_property
    def _hash(self) -> int:
        return hash(self.labels)

    def __hash__(self) -> int:
        return self._hash


def _layer_name(key: str) -> str:
    """``w1``, ``b1`` → ``1``: the trailing layer number; a key without one is a layer of its own."""
    match = re.search(r"(\d+)$", key)
    return match.group(1) if match else key


def layer_groups(shapes: Mapping[str, tuple[int, ...]]) -> ParamGroups:
    """Groups of a params dict flattened by ``jax.flatten_util.ravel_pytree`` (sorted keys, C order).

    Keys sharing a trailing number (``w1`` and ``b1``) form one layer, so weights and bias are normalised
    together as in the paper's code.
    """
    layer_ids: dict[str, int] = {}
    for key in sorted(shapes, key=lambda k: (_layer_name(k), k)):
        layer_ids.setdefault(_layer_name(key), len(layer_ids))
    labels: list[int] = []
    for key in sorted(shapes):
        labels.extend([layer_ids[_layer_name(key)]] * math.prod(shapes[key]))
    return ParamGroups(tuple(labels))


def _grouped(inner: optax.GradientTransformation, groups: ParamGroups) -> optax.GradientTransformation:
    """``inner`` applied to a tuple with one leaf per group; flat vectors in, flat vectors out."""
    order = np.concatenate(groups.indices)
    inverse = np.argsort(order)

    def split(flat: jax.Array) -> tuple[jax.Array, ...]:
        return tuple(flat[index] for index in groups.indices)

    def init(params: jax.Array) -> optax.OptState:
        return inner.init(split(params))

    def update(updates, state, params=None):
        group_updates, state = inner.update(split(updates), state, None if params is None else split(params))
        return jnp.concatenate(group_updates)[inverse], state

    return optax.GradientTransformation(init, update)


def build_optimizer(name: str, lr: float, groups: ParamGroups | None = None) -> optax.GradientTransformation:
    """The optax optimiser ``name`` with an injectable learning rate, per group when ``groups`` is given."""
    require_optimizer("optimizer", name)
    injected = optax.inject_hyperparams(OPTIMIZER_FACTORIES[name])(learning_rate=lr)
    return injected if groups is None else _grouped(injected, groups)


def set_learning_rate(opt_state: optax.OptState, lr: float | jax.Array) -> optax.OptState:
    """The same optimiser state with ``lr`` in place of its learning rate; every moment is kept."""
    current = opt_state.hyperparams["learning_rate"]
    hyperparams = {**opt_state.hyperparams, "learning_rate": jnp.asarray(lr, dtype=current.dtype)}
    return opt_state._replace(hyperparams=hyperparams)
