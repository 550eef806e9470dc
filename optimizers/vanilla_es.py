"""Vanilla-ES (Salimans et al. 2017), the paper's baseline.

ε_i = σ·z_i with z_i ~ N(0, I_n): σ is the deviation *per coordinate* (E‖ε‖² = nσ²), unlike Guided-ES
where σ is the total scale. The estimate is g = 1/(2σ²P)·Σ_i ε_i (f(θ+ε_i) − f(θ−ε_i)), unbiased for
∇f of the Gaussian-smoothed cost, followed by the same optax step and the same NaN guards as Guided-ES.
Surrogates are ignored.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from optimizers.base import OptaxStrategy, StrategyState
from optimizers.estimator import antithetic_candidates, check_antithetic, es_tell
from optimizers.hyperparameters import VanillaESHyper


@functools.partial(jax.jit, static_argnames=("pairs",))
def _vanilla_ask(state: StrategyState, sigma: float, pairs: int) -> tuple[jax.Array, StrategyState]:
    key, noise_key = jax.random.split(state.key)
    perturbations = sigma * jax.random.normal(noise_key, (pairs, state.mean.shape[0]), state.mean.dtype)
    return antithetic_candidates(state.mean, perturbations), dataclasses.replace(state, key=key)


class VanillaES(OptaxStrategy[VanillaESHyper]):
    """``VanillaES(sigma=0.02, pairs=1, optimizer="fromage", lr=0.01)``; σ per coordinate."""

    hyper_type = VanillaESHyper

    def ask(self, state: StrategyState, surrogate: Any = None) -> tuple[jax.Array, StrategyState]:
        return _vanilla_ask(self.conform(state), self.hyper.sigma, pairs=self.hyper.pairs)

    def tell(self, state: StrategyState, candidates: jax.Array, costs: jax.Array) -> StrategyState:
        state = self.conform(state)
        candidates, costs = jnp.asarray(candidates), jnp.asarray(costs)
        check_antithetic(candidates, costs, state.mean.shape[0])
        scale = 1 / (2 * self.hyper.sigma**2)
        return es_tell(state, candidates, costs, scale, self.hyper.lr, self.param_groups)
