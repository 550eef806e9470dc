"""The headless trainer shared by ``ges-drs train``, the dashboard and the experiment runner.

One iteration: read the live configuration; build the surrogate from the DRS (Guided-ES and GD); ask the
strategy for candidates; evaluate the centroid θ and the candidates on the backend in one batch; tell the
strategy; append the record to ``log.jsonl`` and replace ``checkpoint.npz``.

Episode accounting, identical for every method: each backend row is one episode, the centroid's included
(GD's single candidate *is* the centroid, so it costs one episode per iteration). DRS rollouts spent on
surrogates are counted apart in ``sim_rollouts`` (a gradient is one, shooting is T_sim). The budget is
exact: an iteration that would spend more episodes than ``episodes_budget`` leaves is not started, so a
run ends at or below its budget, never past it.

Each record carries the centroid's ``cost`` and, for the pendulum, its ``rig_cost`` (the final-state cost
the paper's rig figure plots, ``sims.pendulum_model.rig_cost``), both from the same episode.
"""

from __future__ import annotations

import dataclasses
import functools
import pickle
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from app.backends import Backend, make_backend
from app.config import ConfigError, TrainConfig
from app.errors import flag
from app.live_config import LiveConfig
from app.run_dir import RunDirectory, RunError, RunWriteError
from app.run_state import (
    NEW_RUN_FIELDS,
    Counters,
    check_fits,
    checkpoint_scalar,
    resumed_config,
    run_finished,
    with_initial_policy,
)
from app.tasks import Task, make_task
from optimizers import CMAES, STRATEGIES, Strategy, Surrogate, SurrogateHyper, build_surrogate, layer_groups
from optimizers.plane import iteration_plane
from optimizers.surrogates import host_cosine
from sims.gradients import Gradient, check_gradient
from sims.reality.pools import PoolSettings

# Changing one of these replaces the backend.
BACKEND_FIELDS = ("backend", "gap", "port")
# What a resume may change: run control, and the rig's port (a device path can change between sessions).
RESUME_OVERRIDES = ("iterations", "episodes_budget", "port")
SETTINGS_LOGGED = (
    "alpha",
    "adaptive_alpha",
    "sigma",
    "beta",
    "lr",
    "pairs",
    "k",
    "toi",
    "optimizer",
    "algo",
    "surrogate",
)


@dataclasses.dataclass(frozen=True)
class TrainerStatus:
    """What a trainer shows the outside (the dashboard, progress bars): a frozen copy, safe to keep."""

    config: TrainConfig
    config_version: int
    counters: Counters
    backend: str
    run_dir: Path | None
    last_record: dict | None


class Trainer:
    """Runs iterations of ``config.algo`` on ``config.env``; ``live`` (optional) supplies changes.

    Its public face: ``step``/``run``, ``status()``, ``switch_backend``, ``close``, and the read-only
    ``config``, ``theta``, ``task``, ``backend``, ``run_dir``, ``live`` and the counters' properties.
    """

    def __init__(
        self,
        config: TrainConfig,
        run_dir: RunDirectory | None = None,
        *,
        live: LiveConfig | None = None,
        pool: PoolSettings | None = None,
        gradient: Gradient = "adjoint",
    ):
        """A trainer at θ0 of ``config`` (no run directory: nothing is written).

        Args:
            config: what to train and how (``TrainConfig``).
            run_dir: where the log and checkpoints go (``create``/``resume`` make one).
            live: the live configuration that supplies changes between iterations (default: a fixed one).
            pool: where a reality model runs its episodes (default: local processes on every core).
            gradient: how the surrogates differentiate the DRS: the simulators' hand-written adjoint, or
                autodiff through the rollout (the reference, slower; the same values).
        """
        check_gradient(gradient)
        self.gradient = gradient
        self.live = live or LiveConfig(config)
        self.pool = pool
        self.config, self.config_version = self.live.snapshot()
        self.run_dir = run_dir
        self.task: Task = with_initial_policy(make_task(self.config), self.config.init_from)
        self.param_groups = layer_groups(self.task.param_shapes)
        self.strategy: Strategy = _make_strategy(self.config, self.task)
        self.state = self.strategy.init(self.task.theta0, _strategy_key(self.config))
        self.backend: Backend = make_backend(self.task, self.config, pool)
        self.counters = Counters()
        self.last_record: dict | None = None
        self.last_candidates: np.ndarray | None = None  # what the last iteration evaluated, for the ghosts

    @classmethod
    def create(
        cls,
        config: TrainConfig,
        path: Path,
        *,
        live: LiveConfig | None = None,
        pool: PoolSettings | None = None,
        gradient: Gradient = "adjoint",
    ) -> Trainer:
        """A new run writing to ``path`` (``RunError`` if a run is already there). The backend connects
        first, so a backend that fails (a rig that does not answer) leaves no directory behind."""
        trainer = cls(config, live=live, pool=pool, gradient=gradient)
        try:
            trainer.run_dir = RunDirectory.create(path, config.to_json())
        except BaseException:
            trainer.close()
            raise
        return trainer

    @classmethod
    def resume(
        cls,
        path: Path,
        *,
        live: LiveConfig | None = None,
        overrides: dict | None = None,
        pool: PoolSettings | None = None,
    ) -> Trainer:
        """Continue the run in ``path`` exactly where its checkpoint left it. ``overrides`` may change
        ``RESUME_OVERRIDES`` only (run control, and the rig's port, which can move between sessions); they
        are no new configuration version. A damaged directory raises ``RunError`` and is left unchanged."""
        overrides = dict(overrides or {})
        refused = sorted(set(overrides) - set(RESUME_OVERRIDES))
        if refused:
            raise RunError(f"{', '.join(flag(name) for name in refused)} cannot change on resume")
        run_dir, checkpoint = RunDirectory.open(path)
        config = resumed_config(run_dir, checkpoint).replace(**overrides)
        trainer = cls(config, run_dir, live=live or LiveConfig(config), pool=pool)
        try:
            if checkpoint is not None:
                trainer._restore(checkpoint)
            trainer.live.reset(trainer.config, trainer.config_version)
            run_dir.commit_resume(trainer.iteration)
        except BaseException:
            trainer.close()
            raise
        return trainer

    # The counters, read-only (``counters`` holds them as one unit).
    iteration = property(lambda self: self.counters.iteration)
    episodes = property(lambda self: self.counters.episodes)
    sim_rollouts = property(lambda self: self.counters.sim_rollouts)
    best_cost = property(lambda self: self.counters.best_cost)
    wall_time = property(lambda self: self.counters.wall_time)

    def status(self) -> TrainerStatus:
        return TrainerStatus(
            self.config,
            self.config_version,
            self.counters,
            self.backend.name,
            self.run_dir.path if self.run_dir is not None else None,
            self.last_record,
        )

    @property
    def theta(self) -> jax.Array:
        return self.state.mean

    @property
    def finished(self) -> bool:
        """Done when ``iterations`` are, or when the next iteration would spend past the episode budget."""
        return run_finished(self.config, self.counters)

    def run(self, on_record: Callable[[dict], None] | None = None) -> list[dict]:
        """Iterate until ``config.iterations`` or the episode budget is reached."""
        records = []
        while not self.finished:
            records.append(self.step())
            if on_record is not None:
                on_record(records[-1])
        return records

    def step(self) -> dict:
        """One iteration; returns its record. A backend failure raises and changes nothing; so does a
        failed write of the log or the checkpoint (``RunWriteError``), which also rolls the trainer
        back to its last checkpoint, so memory and disk never disagree."""
        started = time.perf_counter()
        self._apply(*self.live.snapshot())
        config, theta = self.config, self.state.mean
        surrogate = None
        if config.uses_surrogate:
            hyper = config.surrogate_hyper(self.param_groups)
            surrogate = surrogate_builder(self.task, config.toi, hyper, self.gradient)(theta)
        candidates, asked = self.strategy.ask(self.state, surrogate)
        centroid_is_candidate = config.algo == "gd"
        batch = candidates if centroid_is_candidate else jnp.concatenate([theta[None], candidates])
        evaluation = self.backend.evaluate(np.asarray(batch))
        costs = evaluation.costs
        told = self.strategy.tell(asked, candidates, jnp.asarray(costs[0 if centroid_is_candidate else 1 :]))
        cost = float(costs[0])
        counters = self.counters.after(
            episodes=len(batch),
            sim_rollouts=surrogate.rollouts if surrogate is not None else 0,
            cost=cost,
            seconds=time.perf_counter() - started,
        )
        rig_cost = None if evaluation.rig_costs is None else float(evaluation.rig_costs[0])
        record = self._record(told, counters, cost, rig_cost, surrogate, (theta, candidates))
        if self.run_dir is not None:
            self._persist(record, told, counters)
        self.state, self.counters, self.last_record = told, counters, record
        self.last_candidates = np.asarray(candidates)
        return record

    def _persist(self, record: dict, state: object, counters: Counters) -> None:
        log_length = self.run_dir.log_path.stat().st_size
        try:
            self.run_dir.append(record)
            try:
                self.run_dir.write_checkpoint(self._checkpoint(state, counters))
            except RunWriteError:
                self.run_dir.cut_log(log_length)
                raise
        except RunWriteError:
            self._roll_back()
            raise

    def _roll_back(self) -> None:
        """The state of the last checkpoint (CMA-ES advances its engine in place, and the backend its
        noise counter, so neither can simply be kept)."""
        checkpoint = self.run_dir.read_checkpoint()
        if checkpoint is not None:
            self._restore(checkpoint)
            return
        self.state = self.strategy.init(self.task.theta0, _strategy_key(self.config))
        self.counters = Counters()
        self.backend.episodes_run = 0

    def close(self) -> None:
        self.backend.close()

    def switch_backend(self, backend: Backend, settings: TrainConfig) -> None:
        """Evaluate on ``backend`` from the next iteration: one built elsewhere for ``settings``' backend
        fields, so that a connection that fails changes nothing here (the dashboard connects a rig this
        way). The trainer's configuration and its live configuration take those fields together, so the
        next iteration keeps ``backend``; the old backend is closed."""
        changes = {name: getattr(settings, name) for name in BACKEND_FIELDS}
        old, self.backend = self.backend, backend
        # The live configuration's other pending changes still apply at the next iteration, through
        # ``_apply``, which finds the backend fields already in place and keeps ``backend``.
        self.config = self.config.replace(**changes)
        self.live.update(**changes)
        old.close()

    def _record(
        self,
        state: object,
        counters: Counters,
        cost: float,
        rig_cost: float | None,
        surrogate: Surrogate | None,
        asked: tuple,
    ) -> dict:
        """The log row; ``asked`` is (θ before, the candidates), for its search plane (optimizers.plane)."""
        config = self.config
        estimate = self.strategy.gradient_estimate(state)
        # One device-to-host copy of the surrogate for the cosine, its norm and the plane (NumPy is
        # cheaper than three separate JAX dispatches for these few numbers; ``surrogate_cosine``'s rule).
        gradient = None if surrogate is None else np.asarray(surrogate.as_gradient(), np.float64)
        cosine = None
        if gradient is not None and estimate is not None and config.algo != "gd":
            cosine = host_cosine(gradient, np.asarray(estimate, np.float64))
        diagnostics = self.strategy.diagnostics(state)
        return {
            "iteration": counters.iteration - 1,
            "episodes": counters.episodes,
            "sim_rollouts": counters.sim_rollouts,
            "cost": cost,
            "rig_cost": rig_cost,
            "best_cost": counters.best_cost,
            "surrogate_cosine": cosine,
            "surrogate_norm": float(np.linalg.norm(gradient)) if gradient is not None else None,
            "dropped_surrogates": diagnostics.get("dropped_surrogates", 0),
            "dropped_pairs": diagnostics.get("dropped_pairs", diagnostics.get("nonfinite_costs", 0)),
            # The alpha and beta Guided-ES sampled with (adaptive alpha moves them); None for the others.
            "alpha_in_effect": diagnostics.get("alpha"),
            "beta_in_effect": diagnostics.get("beta"),
            "wall_time": counters.wall_time,
            **{name: getattr(config, name) for name in SETTINGS_LOGGED},
            "backend": config.evaluation_backend,
            "env": config.env,
            "config_version": self.config_version,
            "plane": iteration_plane(self.strategy, state, *asked, gradient),
        }

    def _apply(self, config: TrainConfig, version: int) -> None:
        """Adopt the live configuration before an iteration: new hyperparameters keep the strategy's
        state; a new backend replaces the old one."""
        if version == self.config_version and config == self.config:
            return
        changed = [name for name in NEW_RUN_FIELDS if getattr(config, name) != getattr(self.config, name)]
        if changed:
            raise ConfigError(f"changing {', '.join(changed)} starts a new run; this trainer keeps its own")
        if config.strategy_hyper() != self.strategy.hyper:
            self.strategy = self.strategy.with_hyper(**dataclasses.asdict(config.strategy_hyper()))
        if any(getattr(config, name) != getattr(self.config, name) for name in BACKEND_FIELDS):
            backend = make_backend(self.task, config, self.pool)
            self.backend.close()
            self.backend = backend
        self.config, self.config_version = config, version

    def _checkpoint(self, state: object, counters: Counters) -> dict[str, np.ndarray]:
        arrays = {f"strategy.{name}": value for name, value in self.strategy.state_to_arrays(state).items()}
        arrays.update(counters.to_arrays())
        arrays.update(
            {
                "theta": np.asarray(state.mean),
                "trainer.backend_episodes": np.asarray(getattr(self.backend, "episodes_run", 0)),
                "trainer.config": np.asarray(self.config.to_json()),
                "trainer.config_version": np.asarray(self.config_version),
            }
        )
        return arrays

    def _restore(self, checkpoint: dict[str, np.ndarray]) -> None:
        """Adopt a checkpoint's state after checking it fits this run (``RunError`` otherwise)."""
        where = self.run_dir.checkpoint_path
        prefix = "strategy."
        strategy_arrays = {
            name[len(prefix) :]: value for name, value in checkpoint.items() if name.startswith(prefix)
        }
        counters = Counters.from_arrays(checkpoint, where)
        try:
            state = self.strategy.state_from_arrays(strategy_arrays)
            version = checkpoint_scalar(checkpoint, "trainer.config_version", where)
            backend_episodes = checkpoint_scalar(checkpoint, "trainer.backend_episodes", where)
        except (KeyError, ValueError, TypeError, pickle.UnpicklingError) as error:
            raise RunError(f"checkpoint {where} is corrupted: {error}") from error
        check_fits(state, self.task.theta0, where)
        self.state, self.counters, self.config_version = state, counters, version
        self.backend.episodes_run = backend_episodes


def _strategy_key(config: TrainConfig) -> jax.Array:
    return jax.random.fold_in(jax.random.key(config.seed), 1)


def _make_strategy(config: TrainConfig, task: Task) -> Strategy:
    hyper = config.strategy_hyper()
    if config.algo == "cma":
        return CMAES(hyper)
    return STRATEGIES[config.algo](hyper, param_groups=layer_groups(task.param_shapes))


@functools.cache
def surrogate_builder(
    task: Task, toi: bool, hyper: SurrogateHyper, gradient: Gradient = "adjoint"
) -> Callable[[jax.Array], Surrogate]:
    """The jitted surrogate of ``task``'s DRS cost at θ; cached, so each setting compiles once."""
    cost = task.drs_cost(toi, gradient)
    return jax.jit(lambda theta: build_surrogate(hyper, cost, theta))
