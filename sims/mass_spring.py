"""DiffTaichi's mass-spring robots as a JAX differentiable simulator.

Physics, controller and contact rules follow DiffTaichi's ``examples/mass_spring.py`` step for step, so
that trajectories and gradients match its reference output in float32 (see ``tests/test_mass_spring.py``).
The contact rule is selectable: ``toi=False`` is DiffTaichi's naive rule (a point below the ground that
moves down is stopped, and keeps its position for the step), ``toi=True`` its time-of-impact fix (the point
moves until it reaches the ground within the step, then stops), which is what makes the gradient useful.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sims.population import DEFAULT_CHUNK, as_float_params, check_population_shapes, map_population
from sims.robots import (
    DAMPING,
    DEFAULT_STEPS,
    DT,
    GRAVITY,
    GROUND_HEIGHT,
    HEAD_ID,
    LENGTH_EPSILON,
    N_HIDDEN,
    ROBOT_NAMES,
    TOI_SPEED_EPSILON,
    Robot,
    controller_inputs,
    get_robot,
    policy,
    validate_params,
)

__all__ = [
    "DEFAULT_STEPS",
    "ROBOT_NAMES",
    "Robot",
    "Rollout",
    "get_robot",
    "init_params",
    "population_loss",
    "simulate",
]


class Rollout(NamedTuple):
    """A simulated episode. Row ``t`` of ``act`` is the activation computed from state ``t``; it drives the
    step to state ``t + 1``, so the last row is zero (no step follows), as in DiffTaichi."""

    x: jax.Array  # (steps, n_points, 2)
    v: jax.Array  # (steps, n_points, 2)
    act: jax.Array  # (steps, n_springs)
    loss: jax.Array  # scalar: minus the head's final x


def init_params(robot: str | Robot, key: jax.Array) -> dict[str, jax.Array]:
    """DiffTaichi's initial policy scales: Glorot-like normal weights scaled by 2 and 3, zero biases.

    float32 by default, float64 when JAX's x64 mode is on.
    """
    robot = get_robot(robot)
    dtype = jnp.zeros(()).dtype
    key_w1, key_w2 = jax.random.split(key)
    w1_scale = math.sqrt(2 / (N_HIDDEN + robot.n_inputs)) * 2
    w2_scale = math.sqrt(2 / (N_HIDDEN + robot.n_springs)) * 3
    return {
        "w1": jax.random.normal(key_w1, (N_HIDDEN, robot.n_inputs), dtype) * w1_scale,
        "b1": jnp.zeros((N_HIDDEN,), dtype),
        "w2": jax.random.normal(key_w2, (robot.n_springs, N_HIDDEN), dtype) * w2_scale,
        "b2": jnp.zeros((robot.n_springs,), dtype),
    }


def _contact(old_x: jax.Array, old_v: jax.Array, toi: bool) -> tuple[jax.Array, jax.Array]:
    """Advance positions by one step under the chosen ground contact rule; return (x, v)."""
    dtype = old_x.dtype
    dt = jnp.asarray(DT, dtype)
    ground = jnp.asarray(GROUND_HEIGHT, dtype)
    zero = jnp.zeros_like(old_v)
    if not toi:
        hit = (old_x[:, 1] < ground) & (old_v[:, 1] < 0)
        new_v = jnp.where(hit[:, None], zero, old_v)
        return old_x + dt * new_v, new_v
    predicted_y = old_x[:, 1] + dt * old_v[:, 1]
    hit = (predicted_y < ground) & (old_v[:, 1] < -TOI_SPEED_EPSILON)
    # Divide by a safe value where no impact happens: jnp.where differentiates both branches, and a zero
    # speed would turn the untaken branch's gradient into NaN.
    safe_vy = jnp.where(hit, old_v[:, 1], -1.0)
    time_of_impact = jnp.where(hit, -(old_x[:, 1] - ground) / safe_vy, 0.0)
    new_v = jnp.where(hit[:, None], zero, old_v)
    new_x = old_x + time_of_impact[:, None] * old_v + (dt - time_of_impact)[:, None] * new_v
    return new_x, new_v


def _spring_ops(robot: Robot, dtype, by_incidence: bool):
    """Return (spring vectors from positions, per-point velocity change from spring impulses).

    Two equivalent forms, each faster where it is used (robotB on this 2-core CPU): indexing (a gather
    and a scatter-add) for one rollout and its gradient, 0.8 ms and 3.0 ms against 2.4 ms and 5.6 ms; a
    +1/-1 incidence matrix (two small matrix products) for vmapped populations, 3,700 rollouts/s
    against 2,500 at P = 256 in chunks of 64.
    """
    anchor_a, anchor_b = robot.anchors
    if by_incidence:
        incidence = np.zeros((robot.n_springs, robot.n_points))
        incidence[np.arange(robot.n_springs), anchor_a] += 1.0
        incidence[np.arange(robot.n_springs), anchor_b] -= 1.0
        incidence = jnp.asarray(incidence, dtype)
        return (lambda x: incidence @ x), (lambda impulse: incidence.T @ impulse)

    def scatter(impulse):
        return jnp.zeros((robot.n_points, 2), dtype).at[anchor_a].add(impulse).at[anchor_b].add(-impulse)

    return (lambda x: x[anchor_a] - x[anchor_b]), scatter


def _step_fn(robot: Robot, params: dict[str, jax.Array], toi: bool, by_incidence: bool):
    dtype = params["w1"].dtype
    spring_vectors, impulse_sum = _spring_ops(robot, dtype, by_incidence)
    rest_length = jnp.asarray(robot.rest_length, dtype)
    stiffness = jnp.asarray(robot.stiffness, dtype)
    actuation = jnp.asarray(robot.actuation, dtype)
    dt = jnp.asarray(DT, dtype)
    drag = jnp.asarray(math.exp(-DT * DAMPING), dtype)
    gravity_dv = jnp.asarray([0.0, DT * GRAVITY], dtype)

    def step(state, t):
        x, v = state
        act = policy(params, controller_inputs(robot, t, x, v, xp=jnp), xp=jnp)
        spring_vec = spring_vectors(x)
        length = jnp.sqrt(jnp.sum(spring_vec**2, axis=1)) + LENGTH_EPSILON
        target_length = rest_length * (1.0 + actuation * act)
        impulse = (dt * (length - target_length) * stiffness / length)[:, None] * spring_vec
        old_v = drag * v + gravity_dv - impulse_sum(impulse)
        new_x, new_v = _contact(x, old_v, toi)
        return (new_x, new_v), (new_x, new_v, act)

    return step


def _initial_state(robot: Robot, dtype) -> tuple[jax.Array, jax.Array]:
    x0 = jnp.asarray(robot.points, dtype)
    return x0, jnp.zeros_like(x0)


@functools.partial(jax.jit, static_argnames=("robot", "toi", "steps"))
def _simulate(robot: Robot, params: dict[str, jax.Array], toi: bool, steps: int) -> Rollout:
    dtype = params["w1"].dtype
    x0, v0 = _initial_state(robot, dtype)
    step = _step_fn(robot, params, toi, by_incidence=False)
    _, (xs, vs, acts) = jax.lax.scan(step, (x0, v0), jnp.arange(steps - 1))
    x = jnp.concatenate([x0[None], xs])
    v = jnp.concatenate([v0[None], vs])
    act = jnp.concatenate([acts, jnp.zeros((1, robot.n_springs), dtype)])
    return Rollout(x=x, v=v, act=act, loss=-x[-1, HEAD_ID, 0])


@functools.cache
def _member_loss(robot: Robot, toi: bool, steps: int):
    """The loss of one population member; cached so that its compiled population form is reused."""

    def loss(params: dict[str, jax.Array]) -> jax.Array:
        step = _step_fn(robot, params, toi, by_incidence=True)
        (x_final, _), _ = jax.lax.scan(
            lambda state, t: (step(state, t)[0], None),
            _initial_state(robot, params["w1"].dtype),
            jnp.arange(steps - 1),
        )
        return -x_final[HEAD_ID, 0]

    return loss


def simulate(robot: str | Robot, params: dict, *, toi: bool, steps: int = DEFAULT_STEPS) -> Rollout:
    """Simulate ``steps`` states (row 0 the initial one) of ``robot`` driven by ``params``.

    ``params`` is DiffTaichi's layout: ``w1`` (32, n_inputs), ``b1`` (32,), ``w2`` (n_springs, 32),
    ``b2`` (n_springs,). Differentiable in ``params``, and usable under ``jax.jit`` and ``jax.vmap``.
    NaN parameters give a NaN loss rather than an error.
    """
    robot = get_robot(robot)
    _check_steps(steps)
    validate_params(robot, params)
    return _simulate(robot, as_float_params(params, robot.param_shapes), bool(toi), int(steps))


def _check_steps(steps: int) -> None:
    if not isinstance(steps, (int, np.integer)) or steps < 2:
        raise ValueError(f"steps must be an integer >= 2, got {steps!r}")


def population_loss(
    robot: str | Robot, params: dict, *, toi: bool, steps: int = DEFAULT_STEPS, chunk: int = DEFAULT_CHUNK
) -> jax.Array:
    """The loss of every member of a population: ``params`` holds the same keys as for ``simulate`` with a
    leading population axis. Equal to ``vmap(simulate)(...).loss`` up to float rounding, and faster: the
    population is chunked and spread over all JAX devices (see ``sims.population``)."""
    robot = get_robot(robot)
    _check_steps(steps)
    check_population_shapes(params, robot.param_shapes)
    member = _member_loss(robot, bool(toi), int(steps))
    return map_population(member, as_float_params(params, robot.param_shapes), chunk=chunk)
