"""Surrogate builders and their sign conventions; GradientDescent must descend with either builder."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from app.config import TrainConfig
from optimizers import (
    GradientDescent,
    ParamGroups,
    Surrogate,
    SurrogateHyper,
    build_surrogate,
    gradient_surrogate,
    host_cosine,
    layer_groups,
    orthonormal_basis,
    shooting_surrogate,
    surrogate_cosine,
)

N = 6
CURVATURE = jnp.arange(1.0, N + 1)
TARGET = jnp.linspace(-1.0, 1.0, N)
THETA = jnp.full(N, 0.5)


def cost(theta: jax.Array) -> jax.Array:
    return 0.5 * jnp.sum(CURVATURE * (theta - TARGET) ** 2)


def true_gradient(theta: jax.Array) -> jax.Array:
    return CURVATURE * (theta - TARGET)


def test_gradient_surrogate_points_uphill_and_costs_one_rollout():
    surrogate = gradient_surrogate(cost, THETA)
    np.testing.assert_allclose(surrogate.vector, true_gradient(THETA), rtol=1e-6)
    assert not surrogate.points_downhill and surrogate.rollouts == 1
    np.testing.assert_array_equal(surrogate.as_gradient(), surrogate.vector)


def test_shooting_surrogate_is_theta_sim_minus_theta_and_points_downhill():
    lr, steps = 0.05, 4
    surrogate = shooting_surrogate(cost, THETA, steps=steps, lr=lr, optimizer="sgd")
    theta_sim = THETA
    for _ in range(steps):
        theta_sim = theta_sim - lr * true_gradient(theta_sim)
    np.testing.assert_allclose(surrogate.vector, theta_sim - THETA, rtol=1e-5)
    assert surrogate.points_downhill and surrogate.rollouts == steps
    assert float(surrogate.vector @ true_gradient(THETA)) < 0
    assert float(surrogate.as_gradient() @ true_gradient(THETA)) > 0
    assert float(surrogate_cosine(surrogate, true_gradient(THETA))) > 0.9


def test_builders_compile_and_keep_their_convention_under_jit():
    shoot = jax.jit(lambda theta: shooting_surrogate(cost, theta, steps=3, lr=0.05))
    surrogate = shoot(THETA)
    assert isinstance(surrogate, Surrogate) and surrogate.points_downhill and surrogate.rollouts == 3
    hyper = SurrogateHyper(kind="shooting", sim_steps=3, sim_lr=0.05)
    np.testing.assert_allclose(build_surrogate(hyper, cost, THETA).vector, surrogate.vector, rtol=1e-6)
    assert not build_surrogate(SurrogateHyper(kind="gradient"), cost, THETA).points_downhill


def run_descent(surrogate_of, lr: float, iterations: int = 25) -> float:
    strategy = GradientDescent(optimizer="sgd", lr=lr)
    state = strategy.init(THETA, jax.random.key(0))
    for _ in range(iterations):
        candidates, state = strategy.ask(state, surrogate_of(state.mean))
        state = strategy.tell(state, candidates, jax.vmap(cost)(candidates))
    return float(cost(state.mean))


def test_gradient_descent_descends_with_both_builders():
    start = float(cost(THETA))
    gradient = jax.jit(lambda theta: gradient_surrogate(cost, theta))
    # Two simulator steps of 0.05 make a displacement of about 0.1·∇f: lr 0.5 gives the same step as 0.05.
    shooting = jax.jit(lambda theta: shooting_surrogate(cost, theta, steps=2, lr=0.05, optimizer="sgd"))
    assert run_descent(gradient, lr=0.05) < 0.1 * start
    assert run_descent(shooting, lr=0.5) < 0.1 * start
    # The convention is what makes this work: the bare displacement read as a gradient climbs.
    assert run_descent(lambda theta: shooting(theta).vector, lr=0.5) > start


def test_the_guiding_subspace_ignores_the_sign():
    uphill = gradient_surrogate(cost, THETA).vector
    downhill = shooting_surrogate(cost, THETA, steps=1, lr=0.05, optimizer="sgd").vector
    projectors = []
    for history in (uphill[None], downhill[None]):
        basis, mask = orthonormal_basis(history)
        span = np.asarray(basis)[np.asarray(mask)]
        projectors.append(span.T @ span)
    np.testing.assert_allclose(projectors[0], projectors[1], atol=1e-6)


def test_gradient_descent_needs_a_surrogate_and_drops_a_bad_one():
    strategy = GradientDescent(optimizer="adam", lr=0.1)
    state = strategy.init(THETA, jax.random.key(0))
    with pytest.raises(ValueError, match="needs a surrogate"):
        strategy.ask(state)
    candidates, state = strategy.ask(state, jnp.full(N, jnp.nan))
    np.testing.assert_array_equal(candidates, THETA[None])
    state = strategy.tell(state, candidates, jnp.array([jnp.nan]))
    np.testing.assert_array_equal(state.mean, THETA)
    assert int(state.dropped_surrogates) == 1 and int(state.skipped_updates) == 1


def test_surrogate_cosine_is_nan_when_undefined():
    assert np.isnan(float(surrogate_cosine(jnp.zeros(N), true_gradient(THETA))))
    assert float(surrogate_cosine(true_gradient(THETA), true_gradient(THETA))) == pytest.approx(1.0)


def test_the_host_cosine_follows_surrogate_cosine():
    """The trainer logs ``host_cosine`` on NumPy copies: the same number, and NaN where it is undefined."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        first, second = rng.normal(size=(2, N))
        expected = float(surrogate_cosine(Surrogate(jnp.asarray(first)), jnp.asarray(second)))
        assert host_cosine(first, second) == pytest.approx(expected, rel=1e-5)
    downhill = Surrogate(jnp.asarray(first), points_downhill=True)
    assert host_cosine(np.asarray(downhill.as_gradient()), second) == pytest.approx(
        float(surrogate_cosine(downhill, jnp.asarray(second))), rel=1e-5
    )
    assert np.isnan(host_cosine(np.zeros(N), second)) and np.isnan(host_cosine(first, np.full(N, np.inf)))


def test_shooting_with_layer_groups_normalises_each_layer_as_the_papers_code():
    """Fromage per layer: each layer (here coordinates 0-1 and 2-5) steps by lr·‖θ_layer‖/‖g_layer‖·g,
    then shrinks by 1/√(1 + lr²), which is what the authors' ``update_layer_weights_fromage`` does."""
    groups = ParamGroups((0, 0, 1, 1, 1, 1))
    lr = 0.1
    surrogate = shooting_surrogate(cost, THETA, steps=1, lr=lr, optimizer="fromage", groups=groups)
    gradient = true_gradient(THETA)
    expected = []
    for layer in (slice(0, 2), slice(2, 6)):
        theta, g = THETA[layer], gradient[layer]
        step = theta - lr * g * jnp.linalg.norm(theta) / jnp.linalg.norm(g)
        expected.append(step / jnp.sqrt(1 + lr**2) - theta)
    np.testing.assert_allclose(surrogate.vector, jnp.concatenate(expected), rtol=1e-5)
    whole = shooting_surrogate(cost, THETA, steps=1, lr=lr, optimizer="fromage")
    assert not np.allclose(whole.vector, surrogate.vector)  # one global normalisation differs


def test_the_trainers_shooting_uses_the_strategys_optimiser_and_lr_unless_sim_lr_is_given():
    config = TrainConfig(surrogate="shooting", optimizer="adam", lr=0.003)
    groups = layer_groups({"w1": (2, 3), "b1": (2,)})
    hyper = config.surrogate_hyper(groups)
    assert (hyper.sim_optimizer, hyper.sim_lr, hyper.layer_groups) == ("adam", 0.003, groups)
    assert config.replace(sim_lr=0.05).surrogate_hyper(groups).sim_lr == 0.05
    assert config.replace(surrogate="gradient").surrogate_hyper(groups).layer_groups is None
    old = TrainConfig.from_json('{"sim_lr": 0.01, "surrogate": "shooting"}')  # an older run's config
    assert old.surrogate_hyper().sim_lr == 0.01
