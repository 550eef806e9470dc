"""The state a training session publishes, and the one lock that guards it: the condition variable that
also wakes the training thread and lets ``wait_until`` watch progress. ``TrainingSession`` is a
``PublishedState``; nothing else holds the condition."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace

from app.config import TrainConfig
from app.dashboard import rig_link, runs
from app.dashboard.choices import describe_changes, run_label
from app.dashboard.race import RaceView, result_card
from app.dashboard.state import Event, Policy, Snapshot, Status, status_of
from app.dashboard.worker import ActiveRun
from hardware import RigError

RATE_WINDOW = 20  # iterations over which iterations/s is measured
EVENTS_KEPT = 200
HIDDEN_CHANGES = ("iterations",)  # run control, not a setting a student sees changing


class PublishedState:
    """What the plots, controls and scene read, at their own pace, through ``snapshot`` and
    ``latest_policies``; the session's commands and its thread change it under ``_changed``."""

    def __init__(self, desired: TrainConfig):
        self._changed = threading.Condition()
        self._desired = desired
        self._running = False
        self._curves: list[runs.RunCurve] = []
        self._race: RaceView | None = None
        self._events: deque[Event] = deque(maxlen=EVENTS_KEPT)
        self._status = Status("starting", "starting the first run")
        self._policies: tuple[Policy, ...] = ()
        self._arrivals: deque[float] = deque(maxlen=RATE_WINDOW)
        self._revision = 0
        self._rig = rig_link.NOT_CONNECTED
        self._rig_backend: object | None = None  # the backend the rig's line describes; None after a fault
        self._applied: TrainConfig | None = None  # the settings of the last iteration, for change events

    def note(self, text: str) -> None:
        """A line for the events box from outside the training thread (the server's notices)."""
        with self._changed:
            self._event(None, text)
            self._touch()

    # Reading ---------------------------------------------------------------------------------------

    @property
    def config(self) -> TrainConfig:
        with self._changed:
            return self._desired

    def snapshot(self) -> Snapshot:
        with self._changed:
            race = self._race
            if race is not None:
                race = replace(race, curves=tuple(curve.copy() for curve in race.curves))
            return Snapshot(
                self._revision,
                self._desired,
                self._status,
                tuple(curve.copy() for curve in self._curves),
                tuple(self._events),
                race is not None and not race.finished,
                self._running,
                self._rig,
                race,
            )

    def latest_policies(self) -> tuple[Policy, ...]:
        """The centroids to draw: the current run's, or one per leg while a race runs."""
        with self._changed:
            return self._policies

    def latest_policy(self) -> Policy | None:
        policies = self.latest_policies()
        return policies[0] if policies else None

    def wait_until(self, predicate: Callable[[Snapshot], bool], timeout: float) -> Snapshot:
        """The first snapshot satisfying ``predicate``; ``TimeoutError`` after ``timeout`` seconds."""
        return self._wait(lambda: predicate(self.snapshot()), timeout)

    def wait_for_change(self, revision: int, timeout: float, woken: Callable[[], bool]) -> None:
        """Return once the state is newer than ``revision`` or ``woken()`` holds (``wake`` re-checks it),
        else after ``timeout`` seconds: the refresher redraws after every iteration this way."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while self._revision == revision and not woken():
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._changed.wait(left)

    def wake(self) -> None:
        """Let ``wait_for_change`` re-check its ``woken`` (nothing published changed)."""
        with self._changed:
            self._changed.notify_all()

    def _wait(self, done: Callable[[], bool], timeout: float) -> Snapshot:
        deadline = time.monotonic() + timeout
        with self._changed:
            while not done():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"session did not get there in {timeout} s; status: {self._status}")
                self._changed.wait(left)
            return self.snapshot()

    # Publishing (with the condition held) ----------------------------------------------------------

    def _publish_iteration(self, run: ActiveRun, record: dict, legs: list[ActiveRun] | None) -> None:
        """``record`` of ``run`` (a race leg when ``legs`` are given) joins its curve and the status."""
        run.curve.append(record)
        self._arrivals.append(time.perf_counter())
        if legs is not None:
            self._policies = tuple(leg.policy(leg.curve.label) for leg in legs)
        else:
            if run.trainer.backend is not self._rig_backend:
                self._describe_rig(run.trainer.backend)
            self._note_changes(run, record, run.trainer.config)
            self._policies = (run.policy(stepped=not self._running),)
        self._status = self._status_of(
            run, "training" if self._running else "paused", self._describe_running()
        )
        self._touch()

    def _racing_now(self) -> bool:
        return self._race is not None and not self._race.finished

    def _publish_new_run(self, run: ActiveRun, message: str, event: str) -> None:
        policy = run.policy()
        with self._changed:
            self._curves.append(run.curve)
            self._arrivals.clear()
            self._applied = run.trainer.config
            self._policies = (policy,)
            self._describe_rig(run.trainer.backend)
            self._event(run.trainer.iteration, event)
            self._status = self._status_of(run, "training" if self._running else "paused", message)
            self._touch()

    def _note_changes(self, run: ActiveRun, record: dict, config: TrainConfig) -> None:
        """An event and a marker on the run's curve for the settings that took effect in this iteration;
        the legend and the header then name the settings in effect."""
        changes = describe_changes(self._applied, config, hidden=HIDDEN_CHANGES)
        if changes:
            self._event(record["iteration"], changes)
            moved = self._applied.evaluation_backend != config.evaluation_backend
            run.curve.mark(changes, backend=moved)
            run.curve.label = run_label(run.number, config, run.curve.tag)
        self._applied = config

    def _publish_failure(self, error: Exception, current: ActiveRun | None) -> None:
        """Training pauses with ``error`` in the status, the events and (a rig's) the rig line."""
        self._running = False
        if isinstance(error, RigError):
            self._rig_backend, self._rig = None, rig_link.error_line(error)
        reason = f"{type(error).__name__}: {error}"
        self._event(current.trainer.iteration if current else None, f"error, training paused: {reason}")
        base = self._status if current is None else self._status_of(current, "error", "")
        self._status = replace(base, state="error", message=f"training paused by an error: {reason}")
        self._touch()

    def _event(self, iteration: int | None, text: str) -> None:
        self._events.append(Event(self._curves[-1].number if self._curves else 0, iteration, text))

    def _touch(self) -> None:
        self._revision += 1
        self._changed.notify_all()

    def _describe_running(self) -> str:
        if self._race is not None and not self._race.finished:
            label = f"race on {self._race.plan.env_label}"
        else:
            label = self._curves[-1].label if self._curves else ""
        return f"training {label}" if self._running else f"paused: {label}"

    def _describe_rig(self, backend: object) -> None:
        self._rig_backend, self._rig = backend, rig_link.status_line(backend)

    def _status_of(self, run: ActiveRun, state: str, message: str) -> Status:
        return status_of(run.status(), state, message, run.number, self._arrivals)

    def _finish_race(self, current: ActiveRun | None) -> None:
        """Every leg spent the budget: show the card; the run before the race (``current``) waits, paused."""
        race = self._race
        card = result_card(race.plan, race.curves)
        self._race = replace(race, finished=True, card=card)
        self._running = False
        self._event(None, "race finished: " + card.splitlines()[-1].removeprefix("- "))
        self._policies = (current.policy(),) if current is not None else ()
        message = "race finished: press Start to continue the run, or Race again"
        if current is not None:
            self._status = self._status_of(current, "paused", message)
        self._touch()

    def _cancel_race(self, current: ActiveRun | None) -> None:
        if self._race is not None and not self._race.finished:
            self._race = replace(self._race, finished=True, card="*race cancelled*")
            self._policies = (current.policy(),) if current is not None else ()
            self._event(None, "race cancelled")
