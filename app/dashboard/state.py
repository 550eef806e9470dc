"""What the training session publishes: its status, events, the policies to draw and its snapshots. Built
from the trainer's frozen ``TrainerStatus``; this module imports neither the trainer nor the tasks."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.config import TrainConfig
from app.dashboard.runs import RunCurve
from app.trainer import TrainerStatus


@dataclass(frozen=True)
class Event:
    """A line of the events box: what happened, in which run, at which iteration."""

    run: int
    iteration: int | None
    text: str


@dataclass(frozen=True)
class Status:
    """The current run as the stats panel shows it."""

    state: str  # starting | training | paused | finished | error
    message: str
    run: int = 0
    iterations: int = 0
    episodes: int = 0
    sim_rollouts: int = 0
    best_cost: float = math.inf
    iterations_per_second: float = 0.0
    dropped_surrogates: int = 0
    config_version: int = 0
    run_dir: str = ""


@dataclass(frozen=True)
class Policy:
    """A centroid to draw: θ after ``iterations_done`` iterations of run ``run``, under ``label``."""

    run: int
    iterations_done: int
    theta: np.ndarray
    config: TrainConfig
    label: str = ""
    # The θs the iteration that made ``theta`` evaluated (Guided/Vanilla-ES: θ+ε_1..θ+ε_P, θ−ε_1..θ−ε_P, as
    # ``optimizers.plane`` orders its samples), for drawing them as ghosts; None before the first.
    candidates: np.ndarray | None = None
    # Made by Step (the run paused): the scene then draws ``candidates`` as faint ghosts too (too many
    # rollouts to keep up with while training runs).
    stepped: bool = False


@dataclass(frozen=True)
class Snapshot:
    revision: int
    config: TrainConfig  # what the controls show: the current run's settings plus any pending change
    status: Status
    runs: tuple[RunCurve, ...]
    events: tuple[Event, ...]
    racing: bool
    running: bool
    rig: str  # the rig's status line: connected (where, to what), connecting, not connected, or its error
    race: object | None = None  # the race under way or last finished (``race.RaceView``)


def status_of(
    trainer: TrainerStatus, state: str, message: str, run: int, arrivals: Sequence[float]
) -> Status:
    """The stats of a run from its trainer's status; iterations/s over the record arrival times."""
    record = trainer.last_record or {}
    rate = 0.0
    if len(arrivals) >= 2 and arrivals[-1] > arrivals[0]:
        rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
    counters = trainer.counters
    return Status(
        state=state,
        message=message,
        run=run,
        iterations=counters.iteration,
        episodes=counters.episodes,
        sim_rollouts=counters.sim_rollouts,
        best_cost=counters.best_cost,
        iterations_per_second=rate,
        dropped_surrogates=int(record.get("dropped_surrogates", 0)),
        config_version=trainer.config_version,
        run_dir=str(trainer.run_dir or ""),
    )
