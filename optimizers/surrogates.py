"""Surrogate directions from a differentiable robot simulator (DRS).

A builder is a pure function of a JAX-differentiable cost ``f_drs: (n,) -> scalar`` and θ; wrap it in
``jax.jit`` (with ``f_drs`` closed over) to compile it once. Two conventions of sign meet here:

- ``gradient_surrogate``: ∇f_drs(θ), which points *uphill* (like any gradient of a cost);
- ``shooting_surrogate``: θ_sim − θ after T_sim optimiser steps in the DRS (the paper's Algorithm 2), which
  points *downhill*.

The guiding subspace of Guided-ES is spanned by the direction and does not care about its sign; a
first-order step does. ``Surrogate`` therefore carries its convention, and ``Surrogate.as_gradient``
gives the uphill, gradient-like vector that ``GradientDescent`` hands to optax.

Rollout accounting (``Surrogate.rollouts``): a gradient costs 1 simulator rollout (one forward and one
backward pass); shooting costs T_sim rollouts (one gradient per step; the final θ_sim is not evaluated).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax

from optimizers.hyperparameters import SurrogateHyper
from optimizers.optax_factory import build_optimizer
from optimizers.param_groups import ParamGroups

CostFunction = Callable[[jax.Array], jax.Array]


@dataclass(frozen=True)
class Surrogate:
    """A surrogate direction with its sign convention and its cost in simulator rollouts.

    A JAX pytree: ``vector`` is the leaf, ``points_downhill`` and ``rollouts`` are static.
    """

    vector: jax.Array
    """(n,) direction."""
    points_downhill: bool = False
    """False for gradient-like vectors (∇f_drs), True for descent displacements (θ_sim − θ)."""
    rollouts: int = 1
    """Simulator rollouts spent building it."""

    def as_gradient(self) -> jax.Array:
        """The uphill, gradient-like vector: ``vector`` or ``−vector``."""
        return -self.vector if self.points_downhill else self.vector


jax.tree_util.register_dataclass(
    Surrogate, data_fields=["vector"], meta_fields=["points_downhill", "rollouts"]
)

SurrogateLike = Surrogate | jax.Array
"""What ``ask`` accepts: a ``Surrogate``, or a bare (n,) array read as gradient-like (uphill)."""


def as_surrogate(surrogate: SurrogateLike) -> Surrogate:
    return surrogate if isinstance(surrogate, Surrogate) else Surrogate(jnp.asarray(surrogate))


def is_usable_direction(vector: jax.Array) -> jax.Array:
    """A direction spans something only when it is finite and not all zero (a traced bool)."""
    return jnp.all(jnp.isfinite(vector)) & jnp.any(vector != 0)


def gradient_surrogate(f_drs: CostFunction, theta: jax.Array) -> Surrogate:
    """∇f_drs(θ): uphill, 1 rollout."""
    return Surrogate(jax.grad(f_drs)(theta), points_downhill=False, rollouts=1)


def shooting_surrogate(
    f_drs: CostFunction,
    theta: jax.Array,
    *,
    steps: int,
    lr: float,
    optimizer: str = "fromage",
    groups: ParamGroups | None = None,
) -> Surrogate:
    """θ_sim − θ after ``steps`` (T_sim) steps of a separate optax optimiser on f_drs: downhill.

    θ_sim starts at θ and the simulator's optimiser starts from a fresh state at every call, so the
    surrogate depends on θ alone (and the strategy's optimiser moments are never touched). Fromage, the
    default, scales steps by ‖θ‖: from θ = 0 it barely moves, so start from a non-zero policy. With
    ``groups`` (``layer_groups``) Fromage normalises each layer, as the paper's code does when it shoots
    with the ES's own per-layer optimiser.
    """
    sim_optimizer = build_optimizer(optimizer, lr, groups)
    cost_gradient = jax.grad(f_drs)

    def step(carry, _):
        theta_sim, opt_state = carry
        updates, opt_state = sim_optimizer.update(cost_gradient(theta_sim), opt_state, theta_sim)
        return (optax.apply_updates(theta_sim, updates), opt_state), None

    (theta_sim, _), _ = jax.lax.scan(step, (theta, sim_optimizer.init(theta)), length=steps)
    return Surrogate(theta_sim - theta, points_downhill=True, rollouts=steps)


def build_surrogate(hyper: SurrogateHyper, f_drs: CostFunction, theta: jax.Array) -> Surrogate:
    """The surrogate that ``hyper`` describes (``gradient`` or ``shooting``)."""
    if hyper.kind == "gradient":
        return gradient_surrogate(f_drs, theta)
    return shooting_surrogate(
        f_drs,
        theta,
        steps=hyper.sim_steps,
        lr=hyper.sim_lr,
        optimizer=hyper.sim_optimizer,
        groups=hyper.layer_groups,
    )


def surrogate_cosine(surrogate: SurrogateLike, estimate: jax.Array) -> jax.Array:
    """cos∠(surrogate as a gradient, ES gradient estimate); NaN when either is zero or not finite.

    Positive means the surrogate agrees with what the evaluations say is uphill, whichever builder made it.
    """
    direction = as_surrogate(surrogate).as_gradient()
    norms = jnp.linalg.norm(direction) * jnp.linalg.norm(estimate)
    cosine = jnp.dot(direction, estimate) / jnp.where(norms > 0, norms, 1.0)
    return jnp.where((norms > 0) & jnp.isfinite(norms), cosine, jnp.nan)


def host_cosine(gradient: np.ndarray, estimate: np.ndarray) -> float:
    """``surrogate_cosine`` on host arrays (the surrogate already as a gradient), for the trainer's log."""
    norms = float(np.linalg.norm(gradient) * np.linalg.norm(estimate))
    if norms == 0 or not math.isfinite(norms):
        return math.nan
    return float(gradient @ estimate) / norms
