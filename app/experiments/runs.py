"""One run of a sweep: a configuration, its run directory, and how to bring it to its end.

A run is finished when its trainer says so (the episode budget is spent); ``execute_run`` skips a finished
run, resumes a partial one from its checkpoint, and starts a missing one, so a sweep killed at any point
repeats at most the iteration each run had in flight. A sim-only run (``RunSpec.deploy``) is then
deployed: its final θ is scored on the evaluation backend, once, into ``deployment.json`` beside its log.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.config import TrainConfig
from app.run_dir import CONFIG_FILE, RunDirectory, RunError, json_safe
from app.run_state import Counters, resumed_config, run_finished
from sims.reality.pools import PoolSettings

DEPLOYMENT_FILE = "deployment.json"


@dataclass(frozen=True)
class Deployment:
    """Score a run's final θ on ``config``'s evaluation backend (its seed seeds the noise) over
    ``episodes`` episodes: how a policy trained elsewhere (on the DRS alone) does where it is used."""

    config: TrainConfig
    episodes: int


@dataclass(frozen=True)
class RunSpec:
    """A run of ``method`` with ``seed`` (or of a tuning candidate), written to ``directory``."""

    method: str
    seed: int
    config: TrainConfig
    directory: Path
    deploy: Deployment | None = None
    pool: PoolSettings | None = None
    """Where the run's reality episodes go (default: processes on every core); the executor gives each
    worker its share of the cores."""

    @property
    def label(self) -> str:
        return f"{self.method} seed {self.seed}"

    @property
    def starts_from(self) -> Path | None:
        """The run directory whose final θ this run starts from, if any."""
        return None if self.config.init_from is None else Path(self.config.init_from)


@dataclass(frozen=True)
class RunOutcome:
    spec: RunSpec
    rows: list[dict]
    skipped: bool
    wall_time: float
    deployed: dict | None = None
    """The deployment record of a sim-only run (``deployment.json``), None for the others."""


def execute_run(spec: RunSpec) -> RunOutcome:
    """Run ``spec`` to the end of its budget, resuming or skipping what an earlier sweep wrote."""
    from app.trainer import Trainer

    started = time.perf_counter()
    if (spec.directory / CONFIG_FILE).exists():
        trainer = Trainer.resume(spec.directory, pool=spec.pool)
        if trainer.config != spec.config:
            trainer.close()
            raise RunError(
                f"{spec.directory} holds a run with other settings; remove it or choose another --out"
            )
    else:
        trainer = Trainer.create(spec.config, spec.directory, pool=spec.pool)
    skipped = trainer.finished
    try:
        trainer.run()
        deployed = None if spec.deploy is None else deploy(spec, trainer)
    finally:
        trainer.close()
    rows = RunDirectory(spec.directory).read_log()
    return RunOutcome(spec, rows, skipped, time.perf_counter() - started, deployed)


def deploy(spec: RunSpec, trainer) -> dict:
    """The deployment record of ``spec``'s finished run: read back if written, else measured and written.

    The record holds the final θ's DRS cost, its cost and rig cost (the pendulum's) in each deployment
    episode, their means, and where they were measured."""
    from app.backends import make_backend

    path = spec.directory / DEPLOYMENT_FILE
    if path.exists():
        return json.loads(path.read_text())
    started = time.perf_counter()
    theta = np.asarray(trainer.theta)
    drs = make_backend(trainer.task, trainer.config.replace(backend="drs"))
    drs_cost = float(drs.evaluate(theta[None]).costs[0])
    backend = make_backend(trainer.task, spec.deploy.config, spec.pool)
    try:
        evaluation = backend.evaluate(np.repeat(theta[None], spec.deploy.episodes, axis=0))
    finally:
        backend.close()
    rig_costs = None if evaluation.rig_costs is None else evaluation.rig_costs.tolist()
    record = {
        "backend": spec.deploy.config.evaluation_backend,
        "gap": spec.deploy.config.gap if spec.deploy.config.env == "pendulum" else None,
        "seed": spec.deploy.config.seed,
        "episodes": spec.deploy.episodes,
        "drs_steps": trainer.iteration,
        "drs_cost": drs_cost,
        "costs": evaluation.costs.tolist(),
        "cost": float(np.mean(evaluation.costs)),
        "rig_costs": rig_costs,
        "rig_cost": None if rig_costs is None else float(np.mean(rig_costs)),
        "wall_time": trainer.wall_time + time.perf_counter() - started,
    }
    temporary = path.with_suffix(".tmp")
    safe = {key: _json_value(value) for key, value in record.items()}
    temporary.write_text(json.dumps(safe, indent=1) + "\n")
    temporary.replace(path)
    return json.loads(path.read_text())


def finished_outcome(spec: RunSpec) -> RunOutcome | None:
    """``spec``'s outcome read back from its directory if the run there is finished, else None; nothing
    runs or changes. Finished: its checkpoint has ``spec``'s settings, sits at the log's last row and
    leaves no iteration to start, and a sim-only run has its deployment. A sweep run again thus reports
    its finished runs at once, instead of starting a worker (and JAX) for each to find it done; anything
    else, a damaged directory included, is left to ``execute_run``, which says what is wrong."""
    try:
        run_dir, checkpoint = RunDirectory.open(spec.directory)  # RunError where there is no run
        if checkpoint is None or resumed_config(run_dir, checkpoint) != spec.config:
            return None
        counters = Counters.from_arrays(checkpoint, run_dir.checkpoint_path)
    except RunError:
        return None
    rows = run_dir.read_log()
    if len(rows) != counters.iteration or not run_finished(spec.config, counters):
        return None
    deployed = read_deployment(spec) if spec.deploy is not None else None
    if spec.deploy is not None and deployed is None:
        return None
    return RunOutcome(spec, rows, skipped=True, wall_time=0.0, deployed=deployed)


def finished_runs(specs: Sequence[RunSpec]) -> list[RunOutcome]:
    """The runs of ``specs`` that are finished (``finished_outcome``); nothing is run or changed."""
    return [outcome for outcome in map(finished_outcome, specs) if outcome is not None]


def read_deployment(spec: RunSpec) -> dict | None:
    """The deployment record written for ``spec``, None if there is none yet."""
    path = spec.directory / DEPLOYMENT_FILE
    return json.loads(path.read_text()) if path.exists() else None


def _json_value(value: object) -> object:
    if isinstance(value, list):
        return [json_safe(item) for item in value]
    return json_safe(value)
