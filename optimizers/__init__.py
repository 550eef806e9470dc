"""Evolutionary strategies and first-order baselines over flat parameter vectors.

One ask/tell contract (``optimizers.base``) for every method::

    strategy = GuidedES(sigma=0.1, alpha=0.5, beta=2.0, pairs=10, subspace_dim=1, lr=0.01)
    state = strategy.init(theta0, jax.random.key(0))
    surrogate = gradient_surrogate(f_drs, state.mean)        # or shooting_surrogate(...)
    candidates, state = strategy.ask(state, surrogate)        # (2P, n): [θ+ε_1..θ+ε_P, θ−ε_1..θ−ε_P]
    state = strategy.tell(state, candidates, costs)           # costs from any backend
    strategy = strategy.with_hyper(alpha=0.3)                 # between iterations; the state carries on
    arrays = strategy.state_to_arrays(state)                  # plain arrays for np.savez; exact restore by
    state = strategy.state_from_arrays(arrays)                # a fresh strategy with the same param_groups

``GuidedES(..., param_groups=layer_groups(param_shapes))`` makes Fromage normalise each layer, as the
paper's code does; without groups the flat vector is one group.
"""

from optimizers.base import Strategy, StrategyState
from optimizers.cma_es import CMAES, CMAESState
from optimizers.gradient_descent import GradientDescent
from optimizers.guided_es import RANK_RTOL, GuidedES, guided_perturbations, orthonormal_basis
from optimizers.hyperparameters import (
    OPTIMIZER_NAMES,
    SURROGATE_KINDS,
    CMAESHyper,
    GradientDescentHyper,
    GuidedESHyper,
    SurrogateHyper,
    VanillaESHyper,
)
from optimizers.optax_factory import build_optimizer
from optimizers.param_groups import ParamGroups, layer_groups
from optimizers.surrogates import (
    Surrogate,
    build_surrogate,
    gradient_surrogate,
    host_cosine,
    shooting_surrogate,
    surrogate_cosine,
)
from optimizers.vanilla_es import VanillaES

STRATEGIES: dict[str, type[Strategy]] = {
    "guided": GuidedES,
    "vanilla": VanillaES,
    "cma": CMAES,
    "gd": GradientDescent,
}
"""The trainer's ``--algo`` names."""

__all__ = [
    "CMAES",
    "OPTIMIZER_NAMES",
    "RANK_RTOL",
    "STRATEGIES",
    "SURROGATE_KINDS",
    "CMAESHyper",
    "CMAESState",
    "GradientDescent",
    "GradientDescentHyper",
    "GuidedES",
    "GuidedESHyper",
    "ParamGroups",
    "Strategy",
    "StrategyState",
    "Surrogate",
    "SurrogateHyper",
    "VanillaES",
    "VanillaESHyper",
    "build_optimizer",
    "build_surrogate",
    "gradient_surrogate",
    "guided_perturbations",
    "host_cosine",
    "layer_groups",
    "orthonormal_basis",
    "shooting_surrogate",
    "surrogate_cosine",
]
