"""What a run's checkpoint holds beside the strategy's state, and the checks a resume makes before it
trusts one: the counters as one unit, the configuration to continue with (the checkpoint's, which must be
the same experiment as config.json's), and every per-parameter array sized for the task. Each refusal is a
``RunError`` naming the file and the problem, raised before anything is written."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from app.config import ConfigError, TrainConfig
from app.run_dir import CONFIG_FILE, RunDirectory, RunError
from app.tasks import Task

# Changing one of these is a different experiment: the dashboard starts a new run instead.
NEW_RUN_FIELDS = ("env", "robot", "algo", "seed")


COUNTER_PREFIX = "trainer."


@dataclasses.dataclass(frozen=True)
class Counters:
    """How far a run has come; saved in and restored from the checkpoint as one unit."""

    iteration: int = 0
    episodes: int = 0
    sim_rollouts: int = 0
    best_cost: float = math.inf
    wall_time: float = 0.0

    def after(self, *, episodes: int, sim_rollouts: int, cost: float, seconds: float) -> Counters:
        """The counters once one more iteration spent ``episodes`` and measured ``cost``."""
        best = min(self.best_cost, cost) if math.isfinite(cost) else self.best_cost
        return Counters(
            self.iteration + 1,
            self.episodes + episodes,
            self.sim_rollouts + sim_rollouts,
            best,
            self.wall_time + seconds,
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {COUNTER_PREFIX + f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], where: Path) -> Counters:
        """The saved counters; ``RunError`` naming the field when one is missing or of the wrong kind."""
        values = {}
        for field in dataclasses.fields(cls):
            name = COUNTER_PREFIX + field.name
            value = np.asarray(arrays.get(name, np.asarray("missing")))
            kind = np.integer if field.type == "int" else np.number
            if value.shape != () or not np.issubdtype(value.dtype, kind):
                raise RunError(f"checkpoint {where} is corrupted: {name} is {value.dtype}{list(value.shape)}")
            values[field.name] = int(value) if field.type == "int" else float(value)
        return cls(**values)


def resumed_config(run_dir: RunDirectory, checkpoint: dict[str, np.ndarray] | None) -> TrainConfig:
    """The configuration to continue with: the checkpoint's (it holds the live changes), which must be the
    same experiment as config.json's."""
    try:
        initial = TrainConfig.from_json(run_dir.read_config())
    except (ConfigError, ValueError, TypeError) as error:
        raise RunError(f"{run_dir.path / CONFIG_FILE} is damaged: {error}") from error
    if checkpoint is None:
        return initial
    try:
        config = TrainConfig.from_json(str(checkpoint["trainer.config"]))
    except (ConfigError, ValueError, TypeError, KeyError) as error:
        raise RunError(
            f"checkpoint {run_dir.checkpoint_path} has an unreadable configuration: {error}"
        ) from error
    edited = [name for name in NEW_RUN_FIELDS if getattr(config, name) != getattr(initial, name)]
    if edited:
        name = edited[0]
        raise RunError(
            f"{run_dir.path / CONFIG_FILE} says {name} = {getattr(initial, name)!r} but the checkpoint was "
            f"written for {getattr(config, name)!r}: the directory was edited"
        )
    return config


def checkpoint_scalar(arrays: dict[str, np.ndarray], name: str, where: Path) -> int:
    value = np.asarray(arrays[name])
    if value.shape != () or not np.issubdtype(value.dtype, np.integer):
        raise RunError(f"checkpoint {where} is corrupted: {name} is {value.dtype}{list(value.shape)}")
    return int(value)


def check_fits(state: object, theta0: jax.Array, where: Path) -> None:
    """Every per-parameter array of a restored state has this task's n (else JAX fails much later)."""
    n = theta0.shape[0]
    shapes = {"mean": np.shape(state.mean)}
    for name in ("last_estimate", "surrogate_history"):
        if hasattr(state, name):
            shapes[name] = np.shape(getattr(state, name))
    for name, shape in shapes.items():
        if not shape or shape[-1] != n or (name != "surrogate_history" and len(shape) != 1):
            raise RunError(
                f"checkpoint {where} does not fit this run: strategy {name} has shape {list(shape)}, "
                f"the policy has {n} parameters"
            )


def with_initial_policy(task: Task, init_from: str | None) -> Task:
    """``task`` starting from the final θ of run directory ``init_from`` (None: θ as drawn from the seed)."""
    if init_from is None:
        return task
    source = RunDirectory(Path(init_from))
    if not (source.path / CONFIG_FILE).is_file():
        raise RunError(f"--init-from {init_from} is not a run directory (no {CONFIG_FILE})")
    checkpoint = source.read_checkpoint()  # read only: the source run is not touched
    if checkpoint is None or "theta" not in checkpoint:
        raise RunError(f"--init-from {init_from}: that run has no checkpoint yet; run it first")
    theta = jnp.asarray(checkpoint["theta"], dtype=task.theta0.dtype)
    if theta.shape != task.theta0.shape:
        raise RunError(
            f"--init-from {init_from}: its policy has shape {theta.shape}, this task's {task.theta0.shape}"
        )
    return dataclasses.replace(task, theta0=theta)


def run_finished(config: TrainConfig, counters: Counters) -> bool:
    """Done when ``iterations`` are, or when the next iteration would spend past the episode budget."""
    budget = config.episodes_budget
    over_budget = budget is not None and counters.episodes + config.episodes_per_iteration > budget
    return counters.iteration >= config.iterations or over_budget
