"""Rollouts of the latest centroids for the 3D replay, computed in their own thread.

The solid model is the one the costs come from (the evaluation backend); the ghost of the overlay is the
other one, so the sim-to-real gap is visible. The DRS drawn as the evaluation backend uses the contact the
trainer evaluates with (naive, as in the paper); drawn as the ghost it uses the TOI switch's contact, the
one the surrogates come from. Reality rollouts run on the worker's own models with their own noise, never
on the trainer's backend, whose episode counter decides the training noise.

After Step (the run paused), the 2P policies the iteration evaluated (θ ± ε_i) are rolled out too, on
the evaluation backend's model, and drawn as faint ghosts: the pair is published first, the candidates
follow once their rollouts are done (0.2 s for the pendulum's 12 on its reality model here).

During a race every leg's centroid is drawn (``latest_race``), one rollout at a time, round robin, at
the rate of one rollout pair outside a race; ghosts are not drawn then. The thread runs at a lower CPU
priority than the trainer where the system allows it (Linux: a nice value per thread), and the first
rollout of a new run waits a little for its first iteration, whose compilation it would otherwise slow.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from dataclasses import dataclass, replace

import jax.numpy as jnp
import numpy as np

from app.config import TrainConfig
from app.dashboard.session import TrainingSession
from app.dashboard.state import Policy
from sims import mass_spring, pendulum
from sims.flat_params import unflatten
from sims.pendulum_model import DEFAULT_MODEL, HANGING_ANGLE
from sims.reality.mass_spring import RealityMassSpring
from sims.reality.pendulum import RealityPendulum
from sims.robots import DT as MASS_SPRING_DT
from sims.robots import get_robot

REFRESH_S = 0.5  # at most two rollouts a second (one pair): drawing must not eat the trainer's CPU
POLL_S = 0.05
DRAWING_NOISE_SEED = 1_000_003  # added to the run's seed: the replay's noise is its own
FIRST_ROLLOUT_WAIT_S = 3.0  # a run's θ0 is drawn only if its first iteration has not come by then
NICENESS = 10
FOLLOW_WINDOW_S = 0.5  # the camera follows the robot's centre averaged over this long


@dataclass(frozen=True)
class Replay:
    """One episode to animate. Pendulum: ``angles`` (T,), q from the horizontal, ``velocities`` (T,) and
    the motor command ``command`` (T,) in [-1, 1]. Mass-spring: ``points`` (T, n, 2), ``stretch``
    (T, n_springs) in [-1, 1] (> 0 extending, < 0 contracting, 0 passive) and ``follow`` (T,), the x
    the camera follows."""

    env: str
    robot: str
    dt: float
    source: str
    cost: float
    angles: np.ndarray | None = None
    velocities: np.ndarray | None = None
    command: np.ndarray | None = None
    points: np.ndarray | None = None
    stretch: np.ndarray | None = None
    follow: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return len(self.angles) if self.angles is not None else len(self.points)


@dataclass(frozen=True)
class ReplayPair:
    run: int
    iterations_done: int
    solid: Replay
    ghost: Replay | None
    # After Step: the policies the iteration evaluated around the centroid before it, on the solid's model;
    # ``antithetic``: paired as θ+ε_1..θ+ε_P, θ−ε_1..θ−ε_P (the ES), else independent samples (CMA-ES).
    candidates: tuple[Replay, ...] = ()
    antithetic: bool = True


@dataclass(frozen=True)
class LegReplay:
    """A race leg's centroid: its algorithm (``race.RACE_COLORS`` colours it), label and rollout."""

    algo: str
    label: str
    replay: Replay


def follow_line(points: np.ndarray, dt: float) -> np.ndarray:
    """The robot's centre x over time, averaged over ``FOLLOW_WINDOW_S``: what the camera follows, without
    the sway of every step."""
    centre = points[:, :, 0].mean(axis=1)
    width = max(1, min(len(centre), round(FOLLOW_WINDOW_S / dt)))
    padded = np.pad(centre, (width // 2, width - 1 - width // 2), mode="edge")
    return np.convolve(padded, np.ones(width) / width, mode="valid")


def _robot_replay(robot_name: str, source: str, cost: float, points, stretch) -> Replay:
    points = np.asarray(points, dtype=np.float64)
    return Replay(
        "mass-spring",
        robot_name,
        MASS_SPRING_DT,
        source,
        cost,
        points=points,
        stretch=stretch,
        follow=follow_line(points, MASS_SPRING_DT),
    )


def at_rest(config: TrainConfig) -> ReplayPair:
    """A one-frame replay to draw before the first rollout: hanging pendulum, robot at rest."""
    if config.env == "pendulum":
        replay = Replay(
            "pendulum",
            config.robot,
            DEFAULT_MODEL.dt,
            "at rest",
            float("nan"),
            angles=np.array([HANGING_ANGLE]),
            velocities=np.zeros(1),
            command=np.zeros(1),
        )
    else:
        robot = get_robot(config.robot)
        points = np.asarray(robot.points, dtype=np.float64)[None]
        replay = _robot_replay(config.robot, "at rest", float("nan"), points, np.zeros((1, robot.n_springs)))
    return ReplayPair(0, 0, replay, None)


def is_race(policies: tuple[Policy, ...]) -> bool:
    """Race legs carry their label ("race: Guided-ES"); the current run's policy has none."""
    return bool(policies) and all(policy.label for policy in policies)


class ReplayWorker:
    """Turns the session's latest policies into replays: a ``ReplayPair`` at most every ``refresh_s``
    seconds, or during a race one leg's rollout every ``refresh_s``."""

    def __init__(self, session: TrainingSession, *, refresh_s: float = REFRESH_S):
        self.session = session
        self.refresh_s = refresh_s
        self.overlay = threading.Event()  # set: compute the ghost too
        self._lock = threading.Lock()
        self._latest: ReplayPair | None = None
        self._legs: dict[int, tuple[int, LegReplay]] = {}  # run -> (iterations done, its replay)
        self._race_runs: tuple[int, ...] = ()
        self._first_seen: dict[int, float] = {}  # run -> when its θ0 was first offered
        self._stop = threading.Event()
        # One reality model of each kind, rebuilt when its settings change: the rollouts run in-process.
        self._pendulum: tuple[tuple[float, int], RealityPendulum] | None = None
        self._robot: tuple[str, RealityMassSpring] | None = None
        self._thread = threading.Thread(target=self._run, name="replay-rollouts", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def latest(self) -> ReplayPair | None:
        with self._lock:
            return self._latest

    def latest_race(self) -> tuple[LegReplay, ...] | None:
        """Every race leg's replay while a race is drawn and each leg has one, in the legs' order."""
        with self._lock:
            if not self._race_runs or any(run not in self._legs for run in self._race_runs):
                return None
            return tuple(self._legs[run][1] for run in self._race_runs)

    def _run(self) -> None:
        with contextlib.suppress(AttributeError, OSError):  # lower this thread only (Linux), if allowed
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICENESS)
        state = {"drawn": None, "last": -float("inf")}
        try:
            while not self._stop.wait(POLL_S):
                policies = self.session.latest_policies()
                if not policies or time.monotonic() - state["last"] < self.refresh_s:
                    continue
                try:
                    drew = (
                        self._race_tick(policies)
                        if is_race(policies)
                        else self._single_tick(policies[0], state)
                    )
                except (ValueError, FloatingPointError):
                    # A policy the models refuse to roll out (a non-finite θ) keeps the last replay on
                    # screen; the training thread reports what went wrong with training itself.
                    drew = True
                if drew:
                    state["last"] = time.monotonic()
        finally:
            for cached in (self._pendulum, self._robot):
                if cached is not None:
                    cached[1].close()

    def _worth_drawing(self, policy: Policy) -> bool:
        """A run's θ0 waits ``FIRST_ROLLOUT_WAIT_S`` for its first iteration (compiling, usually)."""
        if policy.iterations_done > 0:
            return True
        first = self._first_seen.setdefault(policy.run, time.monotonic())
        return time.monotonic() - first >= FIRST_ROLLOUT_WAIT_S

    def _single_tick(self, policy: Policy, state: dict) -> bool:
        with_candidates = policy.stepped and policy.candidates is not None
        wanted = (policy.run, policy.iterations_done, self.overlay.is_set(), with_candidates)
        if self._race_runs:  # a race ended: back to the current run's replay, even if it did not move
            with self._lock:
                self._race_runs = ()
        elif wanted == state["drawn"] or not self._worth_drawing(policy):
            return False
        state["drawn"] = wanted
        pair = self._pair(policy, with_ghost=wanted[2])
        with self._lock:
            self._latest, self._race_runs = pair, ()
        if with_candidates:
            config = policy.config
            candidates = tuple(
                self._rollout(config, theta, config.evaluation_backend, as_ghost=False)
                for theta in policy.candidates
            )
            with self._lock:
                if self._latest is pair:  # nothing newer came meanwhile
                    self._latest = replace(pair, candidates=candidates, antithetic=config.algo != "cma")
        return True

    def _race_tick(self, policies: tuple[Policy, ...]) -> bool:
        """One rollout: the leg never drawn, else the one whose drawing is furthest behind."""
        with self._lock:
            self._race_runs = tuple(policy.run for policy in policies)
            self._legs = {run: leg for run, leg in self._legs.items() if run in self._race_runs}
        stale = [
            policy for policy in policies if self._legs.get(policy.run, (-1,))[0] != policy.iterations_done
        ]
        if not stale:
            return False
        policy = min(
            stale, key=lambda p: (p.run in self._legs, self._legs.get(p.run, (0,))[0] - p.iterations_done)
        )
        replay = self._rollout(policy.config, policy.theta, policy.config.evaluation_backend, as_ghost=False)
        leg = LegReplay(policy.config.algo, policy.label.removeprefix("race: "), replay)
        with self._lock:
            self._legs[policy.run] = (policy.iterations_done, leg)
        return True

    def _pair(self, policy: Policy, *, with_ghost: bool) -> ReplayPair:
        evaluated_on = policy.config.evaluation_backend
        config, theta = policy.config, policy.theta
        solid = self._rollout(config, theta, evaluated_on, as_ghost=False)
        ghost = None
        if with_ghost:
            ghost = self._rollout(config, theta, "reality" if evaluated_on == "drs" else "drs", as_ghost=True)
        return ReplayPair(policy.run, policy.iterations_done, solid, ghost)

    def _rollout(self, config: TrainConfig, theta: np.ndarray, model: str, *, as_ghost: bool) -> Replay:
        theta = np.asarray(theta)
        if config.env == "pendulum":
            return self._pendulum_rollout(config, theta, model)
        robot = get_robot(config.robot)
        if model == "drs":
            toi = config.toi and as_ghost
            rollout = mass_spring.simulate(robot, _as_params(theta, robot.param_shapes), toi=toi)
            source = f"simulator, {'TOI' if toi else 'naive'} contact"
        else:
            rollout = self._reality_robot(config.robot).rollout(theta.astype(np.float64))
            source = "reality model"
        actuation = robot.actuation
        scale = np.max(np.abs(actuation)) or 1.0
        stretch = np.clip(np.asarray(rollout.act) * actuation / scale, -1.0, 1.0)
        return _robot_replay(config.robot, source, float(rollout.loss), np.asarray(rollout.x), stretch)

    def _pendulum_rollout(self, config: TrainConfig, theta: np.ndarray, model: str) -> Replay:
        if model == "drs":
            rollout = pendulum.simulate(_as_params(theta, pendulum.PARAM_SHAPES))
            source = "simulator"
        else:
            rollout = self._reality_pendulum(config).rollout(theta.astype(np.float64))
            source = f"reality model (gap {config.gap:g})"
        return Replay(
            "pendulum",
            config.robot,
            DEFAULT_MODEL.dt,
            source,
            float(rollout.cost),
            angles=np.asarray(rollout.q),
            velocities=np.asarray(rollout.dq),
            command=np.asarray(rollout.u),
        )

    def _reality_pendulum(self, config: TrainConfig) -> RealityPendulum:
        key = (config.gap, config.seed)
        if self._pendulum is None or self._pendulum[0] != key:
            if self._pendulum is not None:
                self._pendulum[1].close()
            self._pendulum = (key, RealityPendulum(gap=config.gap, seed=config.seed + DRAWING_NOISE_SEED))
        return self._pendulum[1]

    def _reality_robot(self, name: str) -> RealityMassSpring:
        if self._robot is None or self._robot[0] != name:
            if self._robot is not None:
                self._robot[1].close()
            self._robot = (name, RealityMassSpring(name))
        return self._robot[1]


def _as_params(theta: np.ndarray, shapes: dict[str, tuple[int, ...]]) -> dict[str, jnp.ndarray]:
    """A flat θ as the simulators' parameter dict (``sims.flat_params``' layout is ``ravel_pytree``'s)."""
    return {name: jnp.asarray(value) for name, value in unflatten(theta, shapes).items()}
