"""The pymunk pendulum rig: agreement with the simulator at gap 0, its physics, its noise and its errors."""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
import optax
import pytest

from sims.flat_params import flatten, unflatten
from sims.pendulum import init_params, simulate
from sims.pendulum_model import N_PARAMS, PARAM_SHAPES, PendulumModel, energy, energy_cost
from sims.reality.pendulum import EpisodeSetup, RealityPendulum, RigEffects, run_episode
from sims.reality.pendulum_plant import ReferencePlant, build_rig
from sims.reality.pools import PoolSettings

MGL = 0.125 * 9.8 * 0.155
ENCODER_COUNT = 2 * math.pi / 16384


def random_theta(seed: int) -> np.ndarray:
    return flatten(
        {key: np.asarray(value, np.float64) for key, value in init_params(jax.random.PRNGKey(seed)).items()}
    )


def simulator_cost(theta: np.ndarray, smooth: bool) -> float:
    return float(simulate(unflatten(theta, PARAM_SHAPES), smooth=smooth).cost)


@pytest.fixture(scope="module")
def trained_thetas() -> dict[bool, np.ndarray]:
    """Policies after 30 clipped Adam steps on the simulator: they pump the swing close to the target."""
    trained = {}
    optimiser = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(3e-3))
    for smooth, seed in ((True, 0), (False, 3)):

        @jax.jit
        def train_step(params, state, smooth=smooth):
            gradient = jax.grad(lambda p: simulate(p, smooth=smooth).cost)(params)
            updates, state = optimiser.update(gradient, state)
            return optax.apply_updates(params, updates), state

        params = init_params(jax.random.PRNGKey(seed))
        state = optimiser.init(params)
        for _ in range(30):
            params, state = train_step(params, state)
        trained[smooth] = flatten({key: np.asarray(value, np.float64) for key, value in params.items()})
    return trained


def test_gap_zero_costs_are_within_two_percent_of_the_simulator(trained_thetas):
    cases = [(random_theta(0), True), (random_theta(1), True), (random_theta(8), False)]
    cases += [(trained_thetas[True], True), (trained_thetas[False], False)]
    for theta, smooth in cases:
        expected = simulator_cost(theta, smooth)
        reality = RealityPendulum(gap=0.0, smooth=smooth, pool=PoolSettings(workers=1)).evaluate(theta[None])[
            0
        ]
        assert abs(reality - expected) <= 0.02 * expected, (smooth, reality, expected)
    assert simulator_cost(trained_thetas[True], True) < 5.0  # really trained: the zero policy costs 17.99
    assert simulator_cost(trained_thetas[False], False) < 5.0


@pytest.mark.parametrize("start_angle", [0.0, 1.0])
def test_pymunk_loses_under_one_percent_of_a_passive_swing_in_5_s(start_angle):
    model = PendulumModel(initial_angle=start_angle)
    setup = EpisodeSetup.at_gap(0.0, model=model)
    space, body = build_rig(setup)
    substep_dt = model.dt / setup.substeps
    angles, energies = [], []
    for _ in range(500):
        for _ in range(setup.substeps):
            space.step(substep_dt)
        angles.append(body.angle)
        energies.append(energy(body.angle, body.angular_velocity, model))
    start = model.gravity_torque * math.sin(start_angle)
    above_bottom = start + model.gravity_torque
    assert abs(start - energies[-1]) / above_bottom < 0.01
    assert np.max(np.abs(np.asarray(energies) - start)) / above_bottom < 0.01
    # It swung down through the bottom (-pi/2), up to the mirror angle on the other side, and back.
    assert min(angles) < -math.pi - start_angle + 0.05
    assert max(angles) > start_angle - 0.05


@pytest.mark.parametrize("gap", [1.0, 2.0])
def test_the_zero_policy_hangs_at_rest_on_the_rig(gap):
    rollout = RealityPendulum(gap=gap).rollout(np.zeros(N_PARAMS))
    assert (
        np.max(np.abs(rollout.q - 1.5 * math.pi)) <= ENCODER_COUNT
    )  # friction makes it neither creep nor drift
    assert np.all(rollout.u == 0)
    np.testing.assert_allclose(rollout.cost, 499 * MGL**2, rtol=1e-4)


def test_the_default_gap_changes_an_active_policy_measurably(trained_thetas):
    theta = trained_thetas[True]
    ideal = RealityPendulum(gap=0.0).evaluate(theta[None])[0]
    rig = RealityPendulum(gap=1.0).evaluate(theta[None])[0]
    exaggerated = RealityPendulum(gap=2.0).evaluate(theta[None])[0]
    assert rig > 1.03 * ideal
    assert exaggerated > 1.03 * rig


NO_EFFECTS = RigEffects(
    inertia=PendulumModel().inertia,
    coulomb_friction=0.0,
    current_time_constant=0.0,
    latency=0.0,
    encoder_resolution=0.0,
    velocity_noise=0.0,
)


@pytest.mark.parametrize(
    "effect",
    [
        "inertia",
        "coulomb_friction",
        "current_time_constant",
        "latency",
        "encoder_resolution",
        "velocity_noise",
    ],
)
def test_each_effect_alone_changes_an_active_policys_episode(effect, trained_thetas):
    theta = trained_thetas[True]
    without = RealityPendulum(gap=1.0, rig=NO_EFFECTS).rollout(theta)
    np.testing.assert_allclose(without.cost, RealityPendulum(gap=0.0).rollout(theta).cost, rtol=1e-12)
    only = dataclasses.replace(NO_EFFECTS, **{effect: getattr(RigEffects(), effect)})
    with_effect = RealityPendulum(gap=1.0, rig=only).rollout(theta)
    assert np.max(np.abs(with_effect.q - without.q)) > 1e-6
    assert with_effect.cost != without.cost  # both are episode 0 of seed 0: the difference is the effect


def test_the_gap_scales_every_effect():
    rig, model = RigEffects(), PendulumModel()
    ideal = EpisodeSetup.at_gap(0.0)
    assert ideal.inertia == model.inertia
    assert ideal.coulomb_friction == ideal.current_time_constant == ideal.encoder_resolution == 0
    assert ideal.latency_substeps == 0 and ideal.velocity_noise == 0
    default = EpisodeSetup.at_gap(1.0)
    assert default.inertia == pytest.approx(0.0047583)
    assert default.encoder_resolution == pytest.approx(ENCODER_COUNT)
    assert default.latency_substeps == default.substeps  # one control step
    assert default.coulomb_friction == rig.coulomb_friction and default.velocity_noise == rig.velocity_noise
    half = EpisodeSetup.at_gap(0.5)
    assert half.inertia == pytest.approx((model.inertia + rig.inertia) / 2)
    assert half.latency_substeps == 5 and half.current_time_constant == rig.current_time_constant / 2
    assert EpisodeSetup.at_gap(0.25).latency_substeps == 3  # 2.5 substeps round up
    double = EpisodeSetup.at_gap(2.0)
    assert double.latency_substeps == 2 * double.substeps
    assert double.encoder_resolution == pytest.approx(2 * ENCODER_COUNT)


def test_rollout_fields_follow_the_simulator_convention():
    theta = random_theta(4)
    rollout = RealityPendulum(gap=1.0).rollout(theta)
    assert rollout.q.shape == rollout.dq.shape == rollout.u.shape == (500,)
    assert np.all(rollout.u[:4] == 0) and rollout.u[-1] == 0
    assert 0 < np.max(np.abs(rollout.u)) <= 1
    counts = rollout.q / ENCODER_COUNT
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)  # the controller sees encoder counts
    assert rollout.cost == pytest.approx(float(energy_cost(rollout.q, rollout.dq)), rel=1e-12)


def test_pooled_evaluate_gives_the_serial_costs():
    thetas = np.stack([random_theta(seed) for seed in range(6)])
    serial = RealityPendulum(gap=1.0, seed=3, pool=PoolSettings(workers=1)).evaluate(thetas)
    with RealityPendulum(gap=1.0, seed=3, pool=PoolSettings(workers=2, min_parallel_batch=4)) as pooled_rig:
        pooled = pooled_rig.evaluate(thetas)
        assert pooled_rig._pool._executor is not None  # the batch did go to worker processes
    np.testing.assert_array_equal(serial, pooled)


def test_noise_is_reproducible_from_the_seed_and_fresh_on_every_call():
    thetas = np.stack([random_theta(5), random_theta(6)])
    first = RealityPendulum(gap=1.0, seed=5)
    twin = RealityPendulum(gap=1.0, seed=5)
    calls = [first.evaluate(thetas), first.evaluate(thetas)]
    np.testing.assert_array_equal(calls[0], twin.evaluate(thetas))
    np.testing.assert_array_equal(calls[1], twin.evaluate(thetas))
    assert not np.array_equal(calls[0], calls[1])
    assert not np.array_equal(calls[0], RealityPendulum(gap=1.0, seed=6).evaluate(thetas))
    # Episodes are numbered across calls, so one batch of four is the two calls of two.
    np.testing.assert_array_equal(
        RealityPendulum(gap=1.0, seed=5).evaluate(np.concatenate([thetas, thetas])), np.concatenate(calls)
    )
    # rollout takes the next episode's noise, like evaluate.
    shared = RealityPendulum(gap=1.0, seed=5)
    shared.evaluate(thetas[:1])
    assert shared.rollout(thetas[1]).cost == calls[0][1]
    noiseless = RealityPendulum(gap=0.0, seed=5)
    np.testing.assert_array_equal(noiseless.evaluate(thetas), noiseless.evaluate(thetas))


def test_nan_parameters_give_a_nan_cost():
    theta = random_theta(7)
    theta[100] = np.nan
    assert np.isnan(RealityPendulum(gap=1.0).evaluate(theta[None])[0])


def test_bad_input_raises_value_errors():
    for gap in (-0.1, 2.5, math.nan, "1", True):
        with pytest.raises(ValueError, match=r"gap must be a number in \[0.0, 2.0\]"):
            RealityPendulum(gap=gap)
    with pytest.raises(ValueError, match="seed must be an integer >= 0, got -1"):
        RealityPendulum(seed=-1)
    with pytest.raises(ValueError, match="steps must be an integer >= 2"):
        RealityPendulum(steps=1)
    with pytest.raises(ValueError, match="substeps must be an integer >= 1"):
        RealityPendulum(substeps=0)
    rig = RealityPendulum(gap=1.0)
    with pytest.raises(ValueError, match=r"thetas must have shape \(B, 4801\), got \(3, 4800\)"):
        rig.evaluate(np.zeros((3, 4800)))
    with pytest.raises(ValueError, match=r"got \(4801,\)"):
        rig.evaluate(np.zeros(4801))
    with pytest.raises(ValueError, match=r"theta must have shape \(4801,\), got \(10,\)"):
        rig.rollout(np.zeros(10))
    assert rig.evaluate(np.zeros((0, N_PARAMS))).shape == (0,)


def test_score_gives_the_rig_cost_of_the_final_state_beside_the_cost(trained_thetas):
    """rig_cost = N·(E_T − E_target)², N = 500: what the authors' rig figure plots. The zero policy hangs at
    rest, so both its costs are the gravity torque's: 499·(mgl)² and 500·(mgl)²."""
    thetas = np.stack([trained_thetas[True], np.zeros(N_PARAMS)])
    scored = RealityPendulum(gap=1.0, seed=2).score(thetas)
    np.testing.assert_array_equal(scored.cost, RealityPendulum(gap=1.0, seed=2).evaluate(thetas))
    rollout = RealityPendulum(gap=1.0, seed=2).rollout(thetas[0])  # episode 0: the same noise
    final_error = energy(rollout.q[-1], rollout.dq[-1]) - PendulumModel().target_energy
    assert scored.rig_cost[0] == pytest.approx(500 * final_error**2, rel=1e-12)
    mgl = 0.125 * 9.8 * 0.155
    assert scored.rig_cost[1] == pytest.approx(500 * mgl**2, rel=1e-3)
    assert scored.cost[1] == pytest.approx(499 * mgl**2, rel=1e-3)
    with RealityPendulum(gap=1.0, seed=2, pool=PoolSettings(workers=2, min_parallel_batch=2)) as pooled:
        np.testing.assert_array_equal(pooled.score(thetas).rig_cost, scored.rig_cost)


@pytest.mark.parametrize("gap", [0.0, 1.0, 2.0])
def test_the_direct_chipmunk_substeps_are_pymunks_physics_bit_for_bit(gap):
    setup = EpisodeSetup.at_gap(gap)
    params = unflatten(np.random.default_rng(5).normal(size=N_PARAMS) * 0.2, PARAM_SHAPES)
    fast = run_episode(setup, params, np.random.default_rng(1))
    public = run_episode(setup, params, np.random.default_rng(1), plant_class=ReferencePlant)
    assert np.array_equal(fast.q, public.q) and np.array_equal(fast.dq, public.dq)
    assert np.array_equal(fast.u, public.u) and fast.cost == public.cost
    assert np.ptp(fast.q) > 0.1  # the policy moved the rod: the comparison covers real motion
    theta = np.random.default_rng(6).normal(size=(3, N_PARAMS)) * 0.2
    with RealityPendulum(gap, seed=2) as direct, RealityPendulum(gap, seed=2, plant=ReferencePlant) as ref:
        assert np.array_equal(direct.evaluate(theta), ref.evaluate(theta))
