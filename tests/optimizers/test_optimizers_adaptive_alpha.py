"""Adaptive α for Guided-ES: the alignment measurement (on the DRS pendulum at the tuned σ too), where α goes,
β with it, the probe pairs, resume, the off switch."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from app.config import TrainConfig
from app.errors import ConfigError
from app.experiments.protocol import PENDULUM
from app.trainer import Trainer
from benchmarks.quadratic import make_problem, optimise
from optimizers import GuidedES, GuidedESHyper, guided_perturbations, orthonormal_basis
from optimizers.adaptive_alpha import ALPHA_RANGE, measure_energies
from optimizers.base import SAMPLING_FIELDS
from optimizers.guided_es import sampled_basis
from tests.support import save_and_load

ALPHA_MIN, ALPHA_MAX = ALPHA_RANGE
N = 40
TARGET = jnp.linspace(-1.0, 1.0, N)


def bowl(theta: jax.Array) -> jax.Array:
    return 0.5 * jnp.sum((theta - TARGET) ** 2 * jnp.linspace(1.0, 2.0, N))


def bowl_without_first_coordinate(theta: jax.Array) -> jax.Array:
    """∂f/∂θ_0 = 0 everywhere: a surrogate along e_0 says nothing about ∇f."""
    return bowl(theta.at[0].set(TARGET[0]))


bowl_gradient = jax.jit(jax.grad(bowl))


def exact_gradient(theta: jax.Array, iteration: int) -> jax.Array:
    return bowl_gradient(theta)


def adaptive(**changes) -> GuidedES:
    """One shape of problem for the tests that iterate, so that they share the compiled ask and tell."""
    fields = dict(sigma=0.1, alpha=0.5, beta=2.0, pairs=4, subspace_dim=2, optimizer="sgd", lr=0.05)
    return GuidedES(**{**fields, "adaptive_alpha": True, **changes})


def iterate(strategy: GuidedES, state, cost, surrogate, iterations: int):
    """(state, [(candidates, α, β) per iteration]); ``surrogate(theta, iteration)`` gives the surrogate."""
    batch_cost = jax.jit(jax.vmap(cost))
    trace = []
    for iteration in range(iterations):
        candidates, state = strategy.ask(state, surrogate(state.mean, iteration))
        state = strategy.tell(state, candidates, batch_cost(candidates))
        trace.append((np.asarray(candidates), float(state.alpha), float(state.beta)))
    return state, trace


@functools.partial(jax.jit, static_argnames=("n", "k", "pairs", "draws"))
def energies_of(n: int, k: int, pairs: int, alpha: float, subspace: float, complement: float, draws: int):
    """(Ŝ, Ĉ, measured) over ``draws`` iterations on a linear cost whose gradient has those energies."""
    basis, mask = orthonormal_basis(jax.random.normal(jax.random.key(1), (k, n)))
    direction = jax.random.normal(jax.random.key(2), (n,))
    inside = basis.T @ (basis @ direction)
    outside = direction - inside
    gradient = (
        inside / jnp.linalg.norm(inside) * subspace**0.5
        + outside / jnp.linalg.norm(outside) * complement**0.5
    )

    def one_iteration(key):
        full_key, subspace_key = jax.random.split(key)
        perturbations = guided_perturbations(
            jax.random.normal(full_key, (pairs, n)),
            jax.random.normal(subspace_key, (pairs, k)),
            basis,
            mask,
            0.1,
            alpha,
        )
        return measure_energies(perturbations, 2 * perturbations @ gradient, basis, mask, 0.1, alpha)

    return jax.vmap(one_iteration)(jax.random.split(jax.random.key(0), draws))


def test_the_energy_estimates_are_unbiased_even_where_the_subspace_dominates_the_slopes():
    """k = 2, and the subspace term of the slopes has 6·10⁴ times the variance of the complement's."""
    draws, subspace, complement = 2000, 100.0, 1.0
    subspace_hat, complement_hat, measured = energies_of(500, 2, 5, 0.3, subspace, complement, draws)
    assert bool(measured.all())
    for estimates, truth in ((np.asarray(subspace_hat), subspace), (np.asarray(complement_hat), complement)):
        standard_error = estimates.std() / draws**0.5
        assert abs(estimates.mean() - truth) < 5 * standard_error
        assert standard_error < 0.05 * truth  # the test can tell a bias of 25% from none


def test_alpha_goes_to_its_minimum_when_the_gradient_lies_in_the_subspace():
    strategy = adaptive()
    state, trace = iterate(strategy, strategy.init(jnp.zeros(N), jax.random.key(0)), bowl, exact_gradient, 25)
    alphas = [alpha for _, alpha, _ in trace]
    assert alphas[:2] == pytest.approx([0.5, 0.5])  # one surrogate, then no measurement yet: as configured
    assert alphas[-1] == pytest.approx(ALPHA_MIN)
    subspace_share = 1.0  # with both surrogates spanning ∇f, the estimate has nothing else to explain
    expected_beta = (
        2.0 * (0.5 / N + 0.5 * subspace_share / 2) / (ALPHA_MIN / N + (1 - ALPHA_MIN) * subspace_share / 2)
    )
    assert trace[-1][2] == pytest.approx(expected_beta, rel=1e-3)
    assert float(bowl(state.mean)) < 0.15 * float(bowl(jnp.zeros(N)))  # 0.085 here


def test_alpha_goes_to_its_maximum_when_the_surrogate_is_orthogonal_to_the_gradient():
    strategy = adaptive()
    misleading = jnp.zeros(N).at[0].set(1.0)
    state, trace = iterate(
        strategy,
        strategy.init(jnp.zeros(N), jax.random.key(1)),
        bowl_without_first_coordinate,
        lambda theta, iteration: misleading,
        40,
    )
    alphas = np.array([alpha for _, alpha, _ in trace])
    assert alphas[0] == pytest.approx(0.5)
    assert np.all(alphas[10:] > 0.9) and alphas[-1] == pytest.approx(ALPHA_MAX, abs=5e-3)
    # ρ̂² ≈ 0: β = β·α₀/α_t keeps the (full-space only) scale along ∇f.
    assert trace[-1][2] == pytest.approx(2.0 * 0.5 / alphas[-1], rel=0.02)
    assert float(bowl_without_first_coordinate(state.mean)) < float(
        bowl_without_first_coordinate(jnp.zeros(N))
    )


def test_alpha_stays_in_range_with_a_noisy_surrogate_and_is_one_when_the_surrogate_is_dropped():
    problem = make_problem(N, 2 * N, 0)
    keys = jax.random.split(jax.random.key(3), 50)
    noisy_surrogate = jax.jit(problem.surrogate)

    def surrogate(theta, iteration):
        return jnp.full(N, jnp.nan) if iteration == 20 else noisy_surrogate(theta, keys[iteration])

    strategy = adaptive()
    state, trace = iterate(
        strategy, strategy.init(jnp.zeros(N), jax.random.key(4)), problem.cost, surrogate, 50
    )
    alphas = np.array([alpha for _, alpha, _ in trace])
    betas = np.array([beta for _, _, beta in trace])
    assert alphas[20] == 1.0 and betas[20] == 2.0  # the full space, as configured
    adapted = np.delete(alphas, 20)[2:]
    assert np.all((adapted >= ALPHA_MIN) & (adapted <= ALPHA_MAX))
    assert np.ptp(adapted) > 0.05  # it does move
    assert np.all(np.isfinite(betas) & (betas > 0))
    assert strategy.diagnostics(state)["alpha"] == pytest.approx(alphas[-1])
    assert strategy.diagnostics(state)["dropped_surrogates"] == 1


def test_disabled_the_adaptive_state_changes_nothing_and_the_step_is_the_configured_one():
    strategy = adaptive(adaptive_alpha=False)
    state, _ = iterate(strategy, strategy.init(jnp.zeros(N), jax.random.key(5)), bowl, exact_gradient, 6)
    junk = dataclasses.replace(
        state,
        alpha=jnp.float32(0.07),
        beta=jnp.float32(9.0),
        subspace_energy=jnp.float32(5.0),
        complement_energy=jnp.float32(0.1),
    )
    surrogate = bowl_gradient(state.mean)
    candidates, asked = strategy.ask(state, surrogate)
    junk_candidates, junk_asked = strategy.ask(junk, surrogate)
    np.testing.assert_array_equal(junk_candidates, candidates)
    costs = jax.vmap(bowl)(candidates)
    told = strategy.tell(asked, candidates, costs)
    np.testing.assert_array_equal(strategy.tell(junk_asked, candidates, costs).mean, told.mean)

    perturbations = (candidates[:4] - candidates[4:]) / 2
    estimate = 2.0 / (2 * 0.1**2 * 4) * (costs[:4] - costs[4:]) @ perturbations
    np.testing.assert_allclose(told.mean, state.mean - 0.05 * estimate, rtol=1e-5, atol=1e-7)
    assert strategy.diagnostics(told)["alpha"] == pytest.approx(0.5)
    assert strategy.diagnostics(told)["beta"] == pytest.approx(2.0)


def test_a_checkpoint_keeps_alpha_beta_and_the_averages_and_resume_is_exact():
    problem = make_problem(N, 2 * N, 1)
    keys = jax.random.split(jax.random.key(6), 12)
    noisy_surrogate = jax.jit(problem.surrogate)

    def surrogate(theta, iteration):
        return noisy_surrogate(theta, keys[iteration])

    strategy = adaptive()
    theta0 = jnp.zeros(N)
    straight, straight_trace = iterate(
        strategy, strategy.init(theta0, jax.random.key(7)), problem.cost, surrogate, 12
    )

    half, _ = iterate(strategy, strategy.init(theta0, jax.random.key(7)), problem.cost, surrogate, 6)
    restarted = adaptive()
    restored = restarted.state_from_arrays(save_and_load(strategy.state_to_arrays(half)))
    for name in SAMPLING_FIELDS:
        np.testing.assert_array_equal(getattr(restored, name), getattr(half, name))
    assert float(half.alpha) != 0.5  # the adaptive α is in effect at the split

    resumed, resumed_trace = iterate(
        restarted, restored, problem.cost, lambda theta, iteration: surrogate(theta, iteration + 6), 6
    )
    for (one_go, alpha, beta), (after_restore, resumed_alpha, resumed_beta) in zip(
        straight_trace[6:], resumed_trace, strict=True
    ):
        np.testing.assert_array_equal(one_go, after_restore)
        assert (alpha, beta) == (resumed_alpha, resumed_beta)
    np.testing.assert_array_equal(resumed.mean, straight.mean)
    assert restarted.diagnostics(resumed) == strategy.diagnostics(straight)


def test_a_checkpoint_from_before_adaptive_alpha_restores_the_configured_alpha_and_beta():
    strategy = adaptive(adaptive_alpha=False, alpha=0.3, beta=1.5)
    arrays = strategy.state_to_arrays(strategy.init(jnp.zeros(N), jax.random.key(8)))
    older = {name: value for name, value in arrays.items() if name not in SAMPLING_FIELDS}
    restored = strategy.state_from_arrays(older)
    assert (float(restored.alpha), float(restored.beta)) == pytest.approx((0.3, 1.5))
    assert float(restored.subspace_energy) == float(restored.complement_energy) == 0.0


def test_adaptive_alpha_needs_more_probe_pairs_than_surrogates_and_a_boolean():
    with pytest.raises(ValueError, match=r"probe_pairs = 2 is invalid with adaptive alpha .* must be > 2"):
        GuidedESHyper(adaptive_alpha=True, pairs=1, subspace_dim=2, probe_pairs=2)
    with pytest.raises(ValueError, match="adaptive_alpha = 1 is invalid: must be True or False"):
        GuidedESHyper(adaptive_alpha=1, pairs=3)
    with pytest.raises(ValueError, match=r"probe_sigma = 0 is invalid: must be a finite number > 0"):
        GuidedESHyper(adaptive_alpha=True, probe_sigma=0)
    with pytest.raises(ConfigError, match=r"--probe-pairs = 4 is invalid with --adaptive-alpha and --k = 4"):
        TrainConfig(adaptive_alpha=True, pairs=1, k=4, probe_pairs=4)
    hyper = TrainConfig(adaptive_alpha=True, pairs=1, k=4).strategy_hyper()
    assert hyper.adaptive_alpha and hyper.measurement_pairs == 5  # k + 1 by default
    assert TrainConfig(adaptive_alpha=True, pairs=1, k=4).episodes_per_iteration == 2 * (1 + 5) + 1
    assert TrainConfig(algo="vanilla", adaptive_alpha=True, pairs=1, k=4).episodes_per_iteration == 3
    assert GuidedESHyper(pairs=3, probe_pairs=7).measurement_pairs == 0  # probes only with adaptive α


def test_the_probe_pairs_follow_the_update_pairs_and_leave_them_unchanged():
    """The update's 2P rows are the same with and without adaptive α; 2Q probes at probe σ follow."""
    fixed = adaptive(adaptive_alpha=False, pairs=3)
    state = fixed.init(jnp.linspace(-1.0, 1.0, N), jax.random.key(9))
    surrogate = bowl_gradient(state.mean + 1.0)
    plain, _ = fixed.ask(state, surrogate)
    probing = fixed.with_hyper(adaptive_alpha=True, probe_pairs=4, probe_sigma=0.001)
    candidates, asked = probing.ask(state, surrogate)
    assert candidates.shape == (2 * 3 + 2 * 4, N)
    np.testing.assert_array_equal(candidates[:6], plain)
    probes = (candidates[6:10] - candidates[10:]) / 2
    assert float(jnp.linalg.norm(probes, axis=1).mean()) == pytest.approx(0.001, rel=0.3)
    with pytest.raises(ValueError, match="adaptive alpha expects 14, 2P = 6 for the update and 8 probes"):
        probing.tell(asked, candidates[:6], jax.vmap(bowl)(candidates[:6]))
    told = probing.tell(asked, candidates, jax.vmap(bowl)(candidates))
    expected = fixed.tell(asked, candidates[:6], jax.vmap(bowl)(candidates[:6]))
    np.testing.assert_allclose(told.mean, expected.mean, rtol=1e-6)  # the probes do not move θ


def test_on_the_perturbed_quadratic_adaptive_alpha_beats_the_fixed_alpha_at_equal_evaluations():
    """The setting of ``test_optimizers_quadratic.py``: adaptive α with P = 2 and its Q = k + 1 = 2
    probe pairs spends 8 evaluations an iteration, so the fixed α gets P = 4.

    Seeds 0-3 give f − f* 0.0031-0.0056 adaptive against 0.0088-0.0143 at α = 0.5: the surrogate holds
    only 2-6% of ∇f there, α settles near 0.95 and β near 4. A factor 0.7 leaves room.
    """
    problem = make_problem(200, 400, 0)
    fixed = GuidedES(sigma=0.1, alpha=0.5, beta=2.0, pairs=4, subspace_dim=1, optimizer="sgd", lr=0.2)
    key = jax.random.key(1)
    fixed_gap = problem.gap(optimise(fixed, problem, key, 1000))
    adaptive_gap = problem.gap(optimise(fixed.with_hyper(adaptive_alpha=True, pairs=2), problem, key, 1000))
    assert 0 < adaptive_gap < 0.7 * fixed_gap


# The pendulum's adaptive-α settings before issue 15's protocol tuned them (σ 0.547, P 7): the numbers in
# the docstrings below were measured there. The protocol's (σ 0.703, P 11) are checked as well.
EARLIER_ADAPTIVE = PENDULUM.methods["guided"].replace(
    adaptive_alpha=True, alpha=0.544, pairs=7, k=2, lr=0.0267, sigma=0.547, sim_steps=29
)


def measured_alignment_at_a_frozen_theta(
    seed: int, probe_sigma: float, alpha: float | None = None, settings=EARLIER_ADAPTIVE
):
    """(true ρ², measured ρ̂², α in effect at the end) for the pendulum's adaptive α ``settings`` on the
    noise-free DRS: three real iterations fill the k = 2 surrogate history, then θ and the subspace are
    frozen and 100 more asks and tells measure the alignment there (their energies averaged, so that the
    test judges the estimate, not the exponential average's spread). ``alpha`` fixes the α sampled."""
    config = settings.replace(backend="drs", seed=seed, probe_sigma=probe_sigma)
    trainer = Trainer(config)
    for _ in range(3):
        trainer.step()
    state, strategy = trainer.state, trainer.strategy
    theta = state.mean
    basis, mask = sampled_basis(state)
    gradient = jax.grad(trainer.task.drs_cost(False))(theta)
    inside = basis.T @ ((basis @ gradient) * mask)
    truth = float(inside @ inside / (gradient @ gradient))
    energies = []
    for iteration in range(100):
        if alpha is not None:
            state = dataclasses.replace(
                state, subspace_energy=jnp.float32(0), complement_energy=jnp.float32(0)
            )
            strategy = strategy.with_hyper(alpha=alpha)
        candidates, asked = strategy.ask(state, None)  # no new surrogate: the same subspace guides
        told = strategy.tell(
            asked, candidates, jnp.asarray(trainer.backend.evaluate(np.asarray(candidates)).costs)
        )
        state = dataclasses.replace(told, mean=theta, opt_state=state.opt_state)
        if iteration >= 20:
            energies.append((float(state.subspace_energy), float(state.complement_energy)))
    trainer.close()
    subspace, complement = np.mean(energies, axis=0)
    return truth, max(subspace, 0) / (max(subspace, 0) + complement), float(state.alpha)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("seed", [0, 2])
def test_at_the_tuned_sigma_the_alignment_matches_the_true_split_on_the_drs_pendulum(seed):
    """σ = 0.547, P = 7, k = 2 (the pendulum's adaptive α before the protocol's tuning), noise-free DRS:
    ρ̂² from the probe pairs (σ 0.01) is within a factor 1.5 of ‖UUᵀ∇f‖²/‖∇f‖² from ``jax.grad``
    (measured: 0.0173 for 0.0168 at seed 0, 0.095 for 0.100 at seed 2; seeds 1 and 1001 agree as well).
    α = clip(1 − ρ̂²) then stays near its upper clip, as it should for an alignment this small."""
    truth, estimate, _ = measured_alignment_at_a_frozen_theta(seed, probe_sigma=0.01)
    assert truth / 1.5 <= estimate <= truth * 1.5, (truth, estimate)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("seed", [0, 2])
def test_at_the_protocols_tuned_sigma_the_alignment_matches_too(seed):
    """The same check at ``guided_adaptive``'s settings from the protocol's tuning (σ 0.703, P 11;
    measured: 0.504 for a true 0.450 at seed 0, 0.150 for 0.183 at seed 2)."""
    settings = PENDULUM.methods["guided_adaptive"]
    truth, estimate, _ = measured_alignment_at_a_frozen_theta(seed, probe_sigma=0.01, settings=settings)
    assert truth / 1.5 <= estimate <= truth * 1.5, (truth, estimate)


@pytest.mark.timeout(300)
def test_probes_at_the_update_sigma_misread_the_alignment_which_is_why_they_are_small():
    """The failure the probe σ fixes, kept as a check that the test above can fail: probes at the update's
    σ = 0.547 read 0.0004 for a true 0.100 at seed 2 (and 2.4-6x too low at seeds 0, 1, 1001, where the
    true alignment is 0.009-0.019)."""
    truth, estimate, _ = measured_alignment_at_a_frozen_theta(2, probe_sigma=0.547, alpha=0.5)
    assert estimate < truth / 5, (truth, estimate)
