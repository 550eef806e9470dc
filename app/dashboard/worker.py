"""The trainers of a dashboard session: the current run, and while a race runs, its legs.

Only the training thread calls a ``Worker``, and never with the session's lock held: starting a run
connects its backend (a rig's handshake can take a second), a step runs an iteration. Every method returns
what happened and publishes nothing; the session turns the results into its snapshot. A run that cannot
be created raises and leaves the current run exactly as it was (and creates no directory).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.backends import Backend
from app.config import TrainConfig
from app.dashboard import rig_link, runs
from app.dashboard.choices import MAX_ITERATIONS, environment_label, run_label
from app.dashboard.race import RacePlan
from app.dashboard.state import Policy
from app.live_config import LiveConfig
from app.trainer import Trainer, TrainerStatus


@dataclass
class ActiveRun:
    """A run being trained: its session-local number, its trainer and the curve the plots draw."""

    number: int
    trainer: Trainer
    curve: runs.RunCurve

    def policy(self, label: str = "", *, stepped: bool = False) -> Policy:
        trainer = self.trainer
        return Policy(
            self.number,
            trainer.iteration,
            np.asarray(trainer.theta),
            trainer.config,
            label,
            trainer.last_candidates,
            stepped,
        )

    def status(self) -> TrainerStatus:
        return self.trainer.status()


class Worker:
    def __init__(self, runs_dir: Path):
        self.runs_dir = Path(runs_dir)
        self.current: ActiveRun | None = None
        self.legs: list[ActiveRun] = []

    # The current run --------------------------------------------------------------------------------

    def start_run(self, config: TrainConfig, number: int, tag: str = "") -> ActiveRun:
        """A new run of ``config``, made current; the previous one is closed once this one exists. If it
        needs the rig port the current run holds, the port is handed over first (a serial device is not
        opened twice), and a failure leaves the current run with a closed rig: ``RunStartError.released``."""
        released = self.current is not None and rig_link.holds_port(self.current.trainer.backend, config.port)
        if released:
            self.current.trainer.backend.close()
        try:
            trainer = Trainer.create(
                config, runs.new_run_path(self.runs_dir, number, config), live=LiveConfig(config)
            )
        except Exception as error:
            raise RunStartError(error, released) from error
        run = ActiveRun(number, trainer, self._curve(number, config, trainer, tag))
        self._replace_current(run)
        return run

    def load(self, source: Path, number: int) -> ActiveRun:
        """Continue a copy of the run directory ``source`` as the current run."""
        target = runs.resumed_path(self.runs_dir, source)
        runs.copy_run(source, target)
        try:
            # Run control, not a setting: no new config version, so the resumed log reads as one run.
            trainer = Trainer.resume(target, overrides={"iterations": MAX_ITERATIONS})
        except Exception as error:
            shutil.rmtree(target, ignore_errors=True)  # the copy was made for this run only
            raise RunStartError(error, released=False) from error
        run = ActiveRun(number, trainer, self._curve(number, trainer.config, trainer, f"{source.name} "))
        previous = None
        for record in trainer.run_dir.read_log():  # not yet published: no lock needed
            run.curve.append(record)
            changes = runs.logged_changes(previous, record)
            if changes:
                run.curve.mark(changes, backend=previous["backend"] != record["backend"])
            previous = record
        self._replace_current(run)
        return run

    def save(self, target: Path) -> None:
        runs.copy_run(self.current.trainer.run_dir.path, target)

    @staticmethod
    def step(run: ActiveRun) -> dict:
        """One iteration of ``run``; the session adds the record to the run's curve under its lock."""
        return run.trainer.step()

    def connect_rig(self, target: TrainConfig) -> Backend:
        """A backend on the rig of ``target``'s settings, handshaken, for the current run (``RigError`` or
        ``OSError`` when it does not answer; the current run's own connection to that port is released
        first, see ``rig_link.holds_port``)."""
        return rig_link.connect(self.current.trainer, target)

    # The race ----------------------------------------------------------------------------------------

    def start_race(self, plan: RacePlan, first_number: int) -> list[ActiveRun]:
        """Every leg of ``plan``, created before any is trained; the current run waits, kept."""
        legs: list[ActiveRun] = []
        try:
            for offset, leg in enumerate(plan.legs):
                number = first_number + offset
                trainer = Trainer.create(
                    leg.config,
                    runs.new_run_path(self.runs_dir, number, leg.config),
                    live=LiveConfig(leg.config),
                )
                curve = runs.RunCurve(
                    number,
                    f"race: {leg.label}",
                    plan.env_label,
                    trainer.run_dir.path,
                    parameters=int(trainer.theta.size),
                )
                legs.append(ActiveRun(number, trainer, curve))
        except Exception as error:
            for made in legs:
                made.trainer.close()
            raise RunStartError(error, released=False) from error
        self.end_race()
        self.legs = legs
        return legs

    def end_race(self) -> None:
        for leg in self.legs:
            leg.trainer.close()
        self.legs = []

    def close(self) -> None:
        self.end_race()
        if self.current is not None:
            self.current.trainer.close()
            self.current = None

    def _replace_current(self, run: ActiveRun) -> None:
        if self.current is not None:
            self.current.trainer.close()
        self.current = run

    @staticmethod
    def _curve(number: int, config: TrainConfig, trainer: Trainer, tag: str) -> runs.RunCurve:
        return runs.RunCurve(
            number,
            run_label(number, config, tag),
            environment_label(config),
            trainer.run_dir.path,
            tag=tag,
            parameters=int(trainer.theta.size),
        )


class RunStartError(Exception):
    """A run (or race) could not start; ``released`` says whether the current run's rig was handed over."""

    def __init__(self, error: Exception, released: bool):
        super().__init__(f"{type(error).__name__}: {error}")
        self.error, self.released = error, released
