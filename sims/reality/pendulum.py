"""The pendulum rig as a pymunk model: the simulator's pendulum plus the effects the simulator leaves out.

Physics. A pymunk body of mass ``m`` pinned by a ``PivotJoint`` to the static body at the origin, its
centre of mass at ``l*(cos q, sin q)`` so that ``body.angle`` is ``q``. pymunk's moment is about the centre
of mass, so it is ``J - m*l^2``. Gravity is pymunk's; the motor torque ``k_j*i`` and the friction torques
are applied to the body every substep (a pure torque turns the pinned body about the pivot with ``J``).

Integration. ``SUBSTEPS = 10`` pymunk steps (1 ms) per 10 ms control step, with the joint's
``error_bias`` set to 0 so that it removes its whole position error every step. With pymunk's default
(0.18 % of the error left after one second) the softly corrected joint drains energy: a passive swing
from the horizontal lost 6.3 % of its energy above the bottom in 5 s at 1 ms steps. With full correction
it loses 0.06 % (0.14 % at 5 substeps, 0.03 % at 20), and the energy stays within 0.3 % of its start
throughout (``tests/sims/test_reality_pendulum.py`` checks both).

Measurement. The controller sees the angle at the end of each control step and, as the motor driver's
velocity, the angle's change over the last step divided by ``dt``. That is also what the simulator's
velocity is (semi-implicit Euler gives ``dq[t] = (q[t] - q[t-1])/dt``), so the two agree at gap 0 up to
pymunk's finer integration and one difference no causal plant can remove: the simulator's step applies
command ``t`` as a kick centred on state ``t``, a zero-order hold over the step that follows it, on
average half a step later. For policies trained on the simulator this leaves the gap-0 cost about 1 to 2 %
above the simulator's (a simulator with that half-step delay matches it within 0.25 %).

The gap. One scalar ``gap`` in [0, 2] scales every unmodelled effect: 0 is the simulator's model, 1 the
rig with the ``RigEffects`` defaults, 2 twice as far from the model. Mass, centre of mass, gravity, torque
constant and viscous friction are the model's at every gap. Per effect, with ``h`` the substep:

- inertia ``J(gap) = J_model + gap*(J_rig - J_model)``: 0.00475, 0.0047583 (from the rig's geometry),
  0.0047666 kg m^2 at gap 0, 1, 2.
- Coulomb friction ``-gap*tau_c*tanh(dq/omega_s)``: the tanh (``omega_s`` fixed) gives a pendulum at
  rest no friction, so friction cannot make it creep, and keeps a tiny velocity's sign flips from chattering.
- motor current lag, first order with time constant ``gap*tau_i``: the current follows the commanded
  current by ``i += (u - i)*(1 - exp(-h/(gap*tau_i)))`` every substep (at gap 0, ``i = u``).
- latency: a command acts ``gap*latency`` seconds after the measurement it was computed from, rounded to
  the nearest substep. A fractional gap gives a fraction of a step: at gap 0.5 the first half of step
  ``t`` (5 substeps) still runs command ``t-1``; at gap 2 every step runs the command of two steps before.
- encoder: the measured angle is rounded to a multiple of ``gap*2*pi/16384`` (14 bits at gap 1, 13 at 2).
- velocity noise: ``gap*sigma_v*N(0, 1)`` is added to the measured velocity, independently every step.

The cost is the simulator's ``energy_cost`` (the model's constants) on the measured ``q`` and ``dq``;
``score`` also gives each episode's ``rig_cost``, the final-state cost the paper's rig figure plots.

Step-level plant. ``PendulumPlant`` holds the space and the rig effects and advances them one control
step (or substep) at a time; ``run_episode`` drives it, and so does the serial rig emulator
(``hardware.emulator``), which therefore scores a policy exactly as ``run_episode`` does in lockstep.

Noise. Episode ``n`` of a ``RealityPendulum`` (counted from 0 over all its ``evaluate`` and ``rollout``
calls, in batch order) draws its velocity noise from ``np.random.default_rng(SeedSequence(seed,
spawn_key=(n,)))``. Each episode carries its own seed, so costs do not depend on the batch being run
serially or on worker processes, and successive calls get fresh, reproducible noise.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sims.flat_params import unflatten
from sims.pendulum_model import (
    DEFAULT_MODEL,
    DEFAULT_STEPS,
    HISTORY,
    N_PARAMS,
    PARAM_SHAPES,
    EpisodeCosts,
    PendulumModel,
    Rollout,
    energy_cost,
    episode_costs,
    observation,
    policy,
)
from sims.reality.pendulum_plant import PendulumPlant
from sims.reality.pools import PoolSettings, make_pool

SUBSTEPS = 10
GAP_RANGE = (0.0, 2.0)


@dataclass(frozen=True)
class RigEffects:
    """The rig's unmodelled effects, as they are at gap 1."""

    # m*(0.41^2 + 0.02^2)/12 + m*l^2: the rig's geometry, against the identified 0.00475.
    inertia: float = 0.0047583  # kg m^2, about the pivot
    # Assumed: about 3 % of the motor's full torque (0.065 N m).
    coulomb_friction: float = 0.002  # N m
    coulomb_smoothing_speed: float = 0.01  # rad/s; not scaled by the gap
    # Assumed: a current loop that settles within a control step.
    current_time_constant: float = 0.002  # s
    latency: float = 0.01  # s: one control step between a measurement and its command taking effect
    encoder_resolution: float = 2 * math.pi / 16384  # rad per count: a 14-bit absolute encoder
    # Assumed: the motor driver's velocity estimate.
    velocity_noise: float = 0.02  # rad/s, standard deviation


DEFAULT_RIG = RigEffects()


@dataclass(frozen=True)
class EpisodeSetup:
    """Everything an episode needs, with the gap applied: small and picklable, sent with every episode."""

    model: PendulumModel
    steps: int
    smooth: bool
    substeps: int
    inertia: float
    coulomb_friction: float
    coulomb_smoothing_speed: float
    current_time_constant: float
    latency_substeps: int
    encoder_resolution: float
    velocity_noise: float

    @classmethod
    def at_gap(
        cls,
        gap: float,
        *,
        model: PendulumModel = DEFAULT_MODEL,
        rig: RigEffects = DEFAULT_RIG,
        steps: int = DEFAULT_STEPS,
        smooth: bool = True,
        substeps: int = SUBSTEPS,
    ) -> EpisodeSetup:
        """Scale ``rig``'s effects by ``gap`` (see the module docstring); validate every argument."""
        low, high = GAP_RANGE
        if isinstance(gap, bool) or not isinstance(gap, numbers.Real) or not low <= gap <= high:
            raise ValueError(f"gap must be a number in [{low}, {high}], got {gap!r}")
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 2:
            raise ValueError(f"steps must be an integer >= 2, got {steps!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        inertia = model.inertia + gap * (rig.inertia - model.inertia)
        moment_about_centre = inertia - model.mass * model.com_distance**2
        if not moment_about_centre > 0:
            raise ValueError(
                f"inertia {inertia} at gap {gap} is not above m*l^2 = {model.mass * model.com_distance**2}"
            )
        latency_in_substeps = gap * rig.latency / (model.dt / substeps)
        return cls(
            model=model,
            steps=int(steps),
            smooth=bool(smooth),
            substeps=int(substeps),
            inertia=inertia,
            coulomb_friction=gap * rig.coulomb_friction,
            coulomb_smoothing_speed=rig.coulomb_smoothing_speed,
            current_time_constant=gap * rig.current_time_constant,
            latency_substeps=math.floor(latency_in_substeps + 0.5),
            encoder_resolution=gap * rig.encoder_resolution,
            velocity_noise=gap * rig.velocity_noise,
        )


def run_episode(
    setup: EpisodeSetup,
    params: Mapping[str, np.ndarray],
    rng: np.random.Generator,
    plant_class: Callable[..., PendulumPlant] = PendulumPlant,
) -> Rollout:
    """One episode of ``setup.steps`` measurements; ``u[t]`` is the command computed from measurement ``t``
    (0 for ``t < HISTORY`` and in the last row), which reaches the motor after the latency and the lag.
    ``plant_class(setup, rng)`` makes the plant: another one with ``PendulumPlant``'s interface (the C
    firmware's, ``hardware.host_plant.EulerPlant``, with its own noise generator) is scored the same way."""
    steps = setup.steps
    plant = plant_class(setup, rng)
    q = np.empty(steps)
    dq = np.empty(steps)
    commands = [0.0] * steps
    for t in range(steps):
        q[t], dq[t] = plant.measure()
        if t == steps - 1:
            break
        if t >= HISTORY:
            recent = slice(t, t - HISTORY, -1)
            commands[t] = float(policy(params, observation(q[recent], dq[recent]), smooth=setup.smooth))
        plant.step(commands[t])
    return Rollout(q=q, dq=dq, u=np.asarray(commands), cost=float(energy_cost(q, dq, setup.model)))


def episode_noise_seed(seed: int, episode: int) -> np.random.SeedSequence:
    """The seed of the velocity noise of episode ``episode`` (from 0) of a rig seeded with ``seed``."""
    return np.random.SeedSequence(seed, spawn_key=(episode,))


class _EpisodeTask(NamedTuple):
    setup: EpisodeSetup
    theta: np.ndarray
    noise_seed: np.random.SeedSequence
    plant: type[PendulumPlant] = PendulumPlant


def _episode_costs(task: _EpisodeTask) -> tuple[float, float]:
    """(cost, rig_cost) of one episode: both from the same measured trajectory."""
    params = unflatten(task.theta, PARAM_SHAPES)
    rollout = run_episode(task.setup, params, np.random.default_rng(task.noise_seed), task.plant)
    costs = episode_costs(rollout.q, rollout.dq, task.setup.model)
    return float(costs.cost), float(costs.rig_cost)


class RealityPendulum:
    """The rig at a given ``gap`` from the model, scoring flat policy vectors (``sims.flat_params`` layout).

    ``evaluate`` runs a batch where ``pool`` says (``sims.reality.pools``; default: worker processes on
    every core once a batch holds 8 episodes, in-process below); the costs are the same either way.
    """

    def __init__(
        self,
        gap: float = 1.0,
        seed: int = 0,
        smooth: bool = True,
        *,
        steps: int = DEFAULT_STEPS,
        model: PendulumModel = DEFAULT_MODEL,
        rig: RigEffects = DEFAULT_RIG,
        substeps: int = SUBSTEPS,
        pool: PoolSettings | None = None,
        plant: type[PendulumPlant] = PendulumPlant,
    ):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        self.gap = gap
        self.seed = int(seed)
        self.setup = EpisodeSetup.at_gap(
            gap, model=model, rig=rig, steps=steps, smooth=smooth, substeps=substeps
        )
        self.episodes_run = 0
        self.n_params = N_PARAMS
        self.plant = plant  # ReferencePlant: the same episodes through pymunk's public API, slower
        self._pool = make_pool(pool)

    def evaluate(self, thetas: np.ndarray) -> np.ndarray:
        """The cost of each row of ``thetas`` (B, 4801): one episode each, with its own noise."""
        return self.score(thetas).cost

    def score(self, thetas: np.ndarray) -> EpisodeCosts:
        """``evaluate`` with each episode's rig cost beside its cost: two (B,) arrays, one episode per row."""
        thetas = np.asarray(thetas, dtype=np.float64)
        if thetas.ndim != 2 or thetas.shape[1] != N_PARAMS:
            raise ValueError(f"thetas must have shape (B, {N_PARAMS}), got {thetas.shape}")
        tasks = [
            _EpisodeTask(self.setup, theta, seed, self.plant)
            for theta, seed in zip(thetas, self._next_noise_seeds(len(thetas)), strict=True)
        ]
        pairs = np.asarray(self._pool.map(_episode_costs, tasks), dtype=np.float64).reshape(len(tasks), 2)
        return EpisodeCosts(pairs[:, 0], pairs[:, 1])

    def rollout(self, theta: np.ndarray) -> Rollout:
        """One episode of the flat policy ``theta`` (4801,), with the measured trajectory, in-process."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (N_PARAMS,):
            raise ValueError(f"theta must have shape ({N_PARAMS},), got {theta.shape}")
        (seed,) = self._next_noise_seeds(1)
        params = unflatten(theta, PARAM_SHAPES)
        return run_episode(self.setup, params, np.random.default_rng(seed), self.plant)

    def close(self) -> None:
        """Stop the worker processes, if any were started."""
        self._pool.close()

    def __enter__(self) -> RealityPendulum:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _next_noise_seeds(self, count: int) -> list[np.random.SeedSequence]:
        first = self.episodes_run
        self.episodes_run += count
        return [episode_noise_seed(self.seed, n) for n in range(first, first + count)]
