"""Guided-ES (Maheswaranathan et al. 2019) with DRS surrogates: Algorithm 1 of the paper.

Each iteration, with θ the mean and n = dim θ:

1. a valid surrogate joins the FIFO history of the last k surrogates;
2. U is an orthonormal basis of the span of the *filled* history rows, of size k' <= k;
3. ε_i = σ·(√(α/n)·z_i + √((1−α)/k')·U z'_i), z_i ~ N(0, I_n), z'_i ~ N(0, I_k'), i = 1..P, so that
   ε_i ~ N(0, σ²Σ) with Σ = (α/n)·I + ((1−α)/k')·UUᵀ;
4. candidates θ ± ε_i are evaluated and g = β/(2σ²P)·Σ_i ε_i (f(θ+ε_i) − f(θ−ε_i));
5. θ ← θ + optax_update(g).

tr Σ = 1, so σ is the *total* scale of a perturbation (E‖ε‖² = σ²), not a per-coordinate deviation as
in ``VanillaES``: Guided-ES with α = 1 samples each coordinate with deviation σ/√n.

Robustness:

- a surrogate that is NaN, inf or all zero is not stored; ``dropped_surrogates`` counts it and that
  iteration samples the full space (α = 1), since the evaluations cannot be guided by what it says;
- the basis is built from the history rows normalised to unit length, by SVD, keeping singular values
  above ``RANK_RTOL`` times the largest. Normalising first makes the tolerance independent of the
  surrogates' norms (an exploding DRS gradient must not hide the others); two parallel surrogates give
  k' = 1, and before k surrogates exist k' counts only the filled rows;
- a pair whose cost is NaN or inf leaves the estimate (see ``optimizers.estimator``).

Fromage, the default optimiser, normalises each group of ``param_groups``; the default (no groups) is the
whole vector as one group, because a flat vector carries no layer boundaries. Pass
``param_groups=layer_groups(param_shapes)`` to normalise each layer, weights and bias together, as the
paper's code does.

Where evosax's ``GuidedES`` (0.3) differs, checked in ``tests/test_optimizers_evosax.py``:

- its estimate omits the 1/P: hand it β/P to compare;
- it QR-factorises the whole k-column buffer, zero columns included, and scales the subspace term by
  √((1−α)/k): before k surrogates exist it samples spurious directions that no surrogate spans, and
  gives the real ones too little weight. Here k' counts only what the surrogates span;
- its ``ask`` pushes a missing or NaN gradient into the buffer as a zero column.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from optimizers.base import OptaxStrategy, StrategyState
from optimizers.estimator import antithetic_candidates, check_antithetic, es_tell
from optimizers.hyperparameters import GuidedESHyper
from optimizers.surrogates import SurrogateLike, as_surrogate, is_usable_direction

RANK_RTOL = 1e-4
"""Singular values of the normalised history below this fraction of the largest are dropped: two
surrogates closer than about 2·10⁻⁴ rad (or their float32 rounding) count as one direction."""


def push_surrogate(history: jax.Array, count: jax.Array, surrogate: jax.Array) -> tuple[jax.Array, jax.Array]:
    """FIFO: the oldest row leaves, ``surrogate`` becomes the last row; filled rows stay at the end."""
    k = history.shape[0]
    return jnp.concatenate([history[1:], surrogate[None].astype(history.dtype)]), jnp.minimum(count + 1, k)


def orthonormal_basis(history: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(basis, mask): rows of ``basis`` with ``mask`` True are an orthonormal basis of span(history rows).

    Zero rows (unfilled history) contribute nothing; k' = mask.sum().
    """
    norms = jnp.linalg.norm(history, axis=1, keepdims=True)
    unit_rows = history / jnp.where(norms > 0, norms, 1)
    _, singular_values, basis = jnp.linalg.svd(unit_rows, full_matrices=False)
    return basis, singular_values > RANK_RTOL * singular_values[0]


def guided_perturbations(
    full_noise: jax.Array,
    subspace_noise: jax.Array,
    basis: jax.Array,
    mask: jax.Array,
    sigma: float | jax.Array,
    alpha: float | jax.Array,
) -> jax.Array:
    """ε = σ·(√(α/n)·z + √((1−α)/k')·Uᵀz'), rows of (P, n) ``full_noise`` z and (P, k) ``subspace_noise`` z'.

    Only the ``mask``-ed basis rows count (k' of them); with k' = 0 the full space is sampled (α = 1).
    """
    n = full_noise.shape[-1]
    rank = jnp.sum(mask)
    alpha = jnp.where(rank > 0, alpha, 1.0)
    full_scale = jnp.sqrt(alpha / n)
    subspace_scale = jnp.sqrt((1 - alpha) / jnp.maximum(rank, 1))
    guided = (subspace_noise * mask) @ basis
    return (sigma * (full_scale * full_noise + subspace_scale * guided)).astype(full_noise.dtype)


@functools.partial(jax.jit, static_argnames=("pairs",))
def _guided_ask(
    state: StrategyState, surrogate: jax.Array | None, sigma: float, alpha: float, pairs: int
) -> tuple[jax.Array, StrategyState]:
    key, full_key, subspace_key = jax.random.split(state.key, 3)
    history, count = state.surrogate_history, state.history_count
    if surrogate is None:
        # No new surrogate: the stored history still guides.
        usable, guided = jnp.asarray(False), jnp.asarray(True)
    else:
        usable = is_usable_direction(surrogate)
        pushed_history, pushed_count = push_surrogate(history, count, surrogate)
        history = jnp.where(usable, pushed_history, history)
        count = jnp.where(usable, pushed_count, count)
        guided = usable
    basis, mask = orthonormal_basis(history)
    mask = mask & guided
    n, dtype = state.mean.shape[0], state.mean.dtype
    perturbations = guided_perturbations(
        jax.random.normal(full_key, (pairs, n), dtype),
        jax.random.normal(subspace_key, (pairs, basis.shape[0]), dtype),
        basis,
        mask,
        sigma,
        alpha,
    )
    dropped = jnp.asarray(0, jnp.int32) if surrogate is None else (~usable).astype(jnp.int32)
    state = dataclasses.replace(
        state,
        key=key,
        surrogate_history=history,
        history_count=count,
        surrogate_valid=usable,
        subspace_rank=jnp.sum(mask, dtype=jnp.int32),
        dropped_surrogates=state.dropped_surrogates + dropped,
    )
    return antithetic_candidates(state.mean, perturbations), state


class GuidedES(OptaxStrategy[GuidedESHyper]):
    """Guided-ES over flat θ (see the module docstring for the maths and conventions).

    ``GuidedES(sigma=0.1, alpha=0.5, beta=2.0, pairs=1, subspace_dim=1, optimizer="fromage", lr=0.01)``,
    or ``GuidedES(GuidedESHyper(...), param_groups=layer_groups(shapes))``.

    ``ask(state, surrogate)``: ``surrogate`` is a ``Surrogate`` or an (n,) array (its sign does not
    matter to the subspace); ``None`` adds nothing and guides with the stored history.
    """

    hyper_type = GuidedESHyper

    @property
    def history_length(self) -> int:
        return self.hyper.subspace_dim

    def ask(
        self, state: StrategyState, surrogate: SurrogateLike | None = None
    ) -> tuple[jax.Array, StrategyState]:
        state = self.conform(state)
        vector = None
        if surrogate is not None:
            vector = as_surrogate(surrogate).vector
            if vector.shape != state.mean.shape:
                raise ValueError(f"surrogate has shape {vector.shape}, theta has {state.mean.shape}")
        return _guided_ask(state, vector, self.hyper.sigma, self.hyper.alpha, pairs=self.hyper.pairs)

    def tell(self, state: StrategyState, candidates: jax.Array, costs: jax.Array) -> StrategyState:
        state = self.conform(state)
        candidates, costs = jnp.asarray(candidates), jnp.asarray(costs)
        check_antithetic(candidates, costs, state.mean.shape[0])
        scale = self.hyper.beta / (2 * self.hyper.sigma**2)
        return es_tell(state, candidates, costs, scale, self.hyper.lr, self.param_groups)
