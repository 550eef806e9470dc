"""The training session behind the dashboard: a background thread runs iterations; everything else talks
to it through short calls that never wait for training.

- ``update(**changes)`` validates the whole configuration at once (``ConfigError``: nothing changes) and
  writes the live configuration, which the trainer reads at the start of its next iteration; a change of
  environment, robot, algorithm or seed queues a new run instead.
- ``start``, ``pause``, ``step``, ``reset``, ``race``, ``save_run`` and ``load_run`` set a flag or queue a
  command that the thread executes between iterations; none waits for training.
- ``connect_rig(port)``, and any change of backend settings onto the rig, connects between iterations and
  hands the rig to the trainer only once it has answered, so a failed connection changes nothing.
- ``snapshot()`` and ``latest_policies()`` are what the plots, controls and scene read, at their own pace.

Its lock (``PublishedState``'s condition) is never held while a trainer steps, starts or closes, nor while
a rig handshakes: the ``Worker`` and ``rig_link`` do that work and return what happened; only the session
publishes. A failing iteration pauses training with the error shown and changes nothing, so a corrected
setting (or a reconnected rig) and Start continue the run; a new run that cannot start leaves the current
one as it was.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from app.config import TrainConfig
from app.dashboard import rig_link, runs
from app.dashboard.choices import (
    MAX_ITERATIONS,
    adjust_settings,
    sigma_norm_of,
)
from app.dashboard.published import PublishedState
from app.dashboard.race import RaceView, next_leg, race_plan
from app.dashboard.state import Snapshot
from app.dashboard.worker import ActiveRun, RunStartError, Worker
from app.trainer import NEW_RUN_FIELDS, Trainer
from hardware import RigError

IDLE_WAIT_S = 0.5  # the thread re-checks its flags at least this often, so stop() never waits long


class TrainingSession(PublishedState):
    """Trains in a background thread; ``start_thread()`` begins with a first run of ``config``."""

    def __init__(self, config: TrainConfig, runs_dir: Path, *, autostart: bool = True):
        super().__init__(config.replace(iterations=MAX_ITERATIONS))
        self.runs_dir = Path(runs_dir)
        self._worker = Worker(self.runs_dir)  # touched only by the training thread
        self._sigma_norm = sigma_norm_of(self._desired)  # σ as a norm, unclamped (see adjust_settings)
        self._running, self._step_requests, self._stopping, self._busy = autostart, 0, False, False
        self._commands: deque[Callable[[], None]] = deque([self._start_desired_run])
        self._runs_made = 0  # run numbers handed out, race legs included
        self._rig_request: dict[str, Any] | None = None  # backend settings waiting for the rig to answer
        self._thread = threading.Thread(target=self._run, name="training-session", daemon=True)

    # Lifecycle -------------------------------------------------------------------------------------

    def start_thread(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 30.0) -> None:
        """Stop after the iteration in flight and close every trainer's backend."""
        with self._changed:
            self._stopping = True
            self._changed.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)

    # Commands (called from GUI callbacks: they return at once) ---------------------------------------

    def start(self) -> None:
        with self._changed:
            if self._worker.current is None:
                self._queue(self._start_desired_run)  # the last start failed: try again
            self._running = True
            self._status = replace(self._status, state="training", message=self._describe_running())
            self._touch()

    def pause(self) -> None:
        """No new iteration starts; the one in flight finishes and is recorded."""
        with self._changed:
            self._running, self._step_requests = False, 0
            self._status = replace(self._status, state="paused", message=self._describe_running())
            self._touch()

    def step(self) -> None:
        """Pause, then run exactly one more iteration (of the race's next leg while racing)."""
        with self._changed:
            self._running = False
            self._step_requests += 1
            self._touch()

    def reset(self) -> None:
        """A new run from θ0 with the current settings; the previous curves stay in the plots."""
        with self._changed:
            self._cancel_race(self._worker.current)
            self._commands.append(self._start_desired_run)
            self._touch()

    def race(self) -> None:
        """Guided-ES, Vanilla-ES and CMA-ES side by side (``app.dashboard.race``); ConfigError on the rig."""
        with self._changed:
            race_plan(self._desired)  # refuses at once what cannot race
            self._commands.append(self._start_race)
            self._touch()

    def update(self, *, new_run: bool = False, **changes: Any) -> list[str]:
        """Apply ``changes`` from the next iteration (or as a new run; ``new_run``: always as a new run, the
        current one untouched); returns notices of settings that followed. ``ConfigError`` names the bad
        value and its range, and nothing changes. Backend settings on the rig apply once it has answered,
        as with ``connect_rig``."""
        return self._change(changes, reconnect=False, new_run=new_run)

    def connect_rig(self, port: str | None) -> None:
        """Evaluate on the pendulum rig at ``port`` (a device path or a pyserial URL; None: the built-in
        emulator) from the first iteration after it answers; connecting again reconnects. The attempt
        runs on the training thread without the lock; only a connected rig reaches the trainer."""
        self._change({"backend": "hardware", "port": port}, reconnect=True)

    def _change(self, changes: dict[str, Any], *, reconnect: bool, new_run: bool = False) -> list[str]:
        with self._changed:
            before = self._desired
            after, notices = adjust_settings(before, before.replace(**changes), self._sigma_norm)
            if "sigma" in changes:  # typed: the new perturbation norm to keep across algorithms
                self._sigma_norm = sigma_norm_of(after)
            if "backend" in changes or "port" in changes:
                self._cancel_rig_request()  # a later choice of backend wins over an attempt in flight
            if after == before and not (reconnect or new_run):
                return notices
            current = self._current_config()
            if (
                new_run
                or current is None
                or any(getattr(after, f) != getattr(current, f) for f in NEW_RUN_FIELDS)
            ):
                self._desired = after
                self._cancel_rig_request()  # the new run connects for itself
                self._cancel_race(self._worker.current)
                self._queue(self._start_desired_run)
            elif reconnect or rig_link.needs_connection(before, after):
                self._desired = after.replace(**rig_link.backend_settings(before))
                self._write_live()
                self._rig_request = rig_link.backend_settings(after)
                self._queue(self._connect_rig_requested)
                self._rig = rig_link.connecting_line(after.port)
            else:
                self._desired = after
                self._write_live()
            self._touch()
            return notices

    def save_run(self, name: str) -> Path:
        """Copy the current run directory to ``runs_dir/name`` between iterations."""
        target = runs.save_path(self.runs_dir, name)
        with self._changed:
            self._commands.append(lambda: self._save(target))
            self._touch()
        return target

    def load_run(self, name: str) -> None:
        """Continue a run directory of ``runs_dir`` (a copy of it) as the current run."""
        source = runs.load_source(self.runs_dir, name)
        with self._changed:
            self._cancel_race(self._worker.current)
            self._commands.append(lambda: self._load(source))
            self._touch()

    # Reading (see PublishedState for the snapshot and waits) ------------------------------------------

    @property
    def trainer(self) -> Trainer | None:
        """The current run's trainer. The training thread owns it: touch it only while ``wait_idle`` holds
        (paused, nothing queued, nothing in flight)."""
        current = self._worker.current
        return current.trainer if current is not None else None

    def wait_idle(self, timeout: float) -> Snapshot:
        """Wait until no iteration is in flight or due (after ``pause``, the one in flight has finished)."""
        return self._wait(
            lambda: not (self._busy or self._commands or self._running or self._step_requests), timeout
        )

    # The training thread ---------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while (work := self._next_work()) is not None:
                try:
                    work()
                except Exception as error:  # a failing command must not end the session: show it
                    with self._changed:
                        self._step_requests = 0
                        self._publish_failure(error, self._worker.current)
                finally:
                    with self._changed:
                        self._busy = False
                        self._changed.notify_all()
        finally:
            self._worker.close()

    def _next_work(self) -> Callable[[], None] | None:
        with self._changed:
            while not self._stopping:
                if self._commands:
                    self._busy = True
                    return self._commands.popleft()
                if self._worker.legs and not self._racing_now():  # a finished or cancelled race
                    self._busy = True
                    return self._worker.end_race
                work = self._iteration_due()
                if work is not None:
                    self._busy = True
                    return work
                self._changed.wait(IDLE_WAIT_S)
            return None

    def _iteration_due(self) -> Callable[[], None] | None:
        """The next iteration to run (a race leg's while racing), or None; called with the lock held."""
        if not (self._running or self._step_requests):
            return None
        if self._racing_now():
            legs = self._worker.legs
            index = next_leg([leg.trainer.episodes for leg in legs], [leg.trainer.finished for leg in legs])
            if index is None:
                self._step_requests = 0
                self._finish_race(self._worker.current)
                return None
            run = legs[index]
        else:
            run = self._worker.current
            if run is None:
                return None
            if self._budget_spent(run):
                self._pause_at_budget(run)
                return None
        if not self._running:
            self._step_requests -= 1
        return lambda: self._iterate(run)

    def _iterate(self, run: ActiveRun) -> None:
        try:
            record = Worker.step(run)
        except Exception as error:
            with self._changed:
                self._step_requests = 0
                self._publish_failure(error, run)
            return
        with self._changed:
            self._publish_iteration(run, record, self._worker.legs if self._racing_now() else None)

    def _budget_spent(self, run: ActiveRun) -> bool:
        """The next iteration would spend past the budget shown (exact budgets, as the trainer's)."""
        budget = self._desired.episodes_budget
        return budget is not None and run.trainer.episodes + self._desired.episodes_per_iteration > budget

    def _pause_at_budget(self, run: ActiveRun) -> None:
        self._running, self._step_requests = False, 0
        self._status = self._status_of(
            run, "finished", f"episode budget of {run.trainer.episodes} reached: raise it, or press Reset"
        )
        self._event(run.trainer.iteration, "episode budget reached; paused")
        self._touch()

    # Commands run on the training thread ------------------------------------------------------------

    def _start_desired_run(self) -> None:
        with self._changed:
            config, number = self._desired, self._next_number()
        try:
            run = self._worker.start_run(config, number)
        except RunStartError as failure:
            self._keep_previous(failure)
            return
        self._publish_new_run(
            run, f"new run {run.curve.label}", f"new run {run.curve.label} in {run.curve.path}"
        )

    def _start_race(self) -> None:
        with self._changed:
            plan = race_plan(self._desired)
            first = self._runs_made + 1
            self._runs_made += len(plan.legs)
        try:
            legs = self._worker.start_race(plan, first)
        except RunStartError as failure:
            self._keep_previous(failure)
            return
        with self._changed:
            self._race = RaceView(plan, tuple(leg.curve for leg in legs), False, "")
            self._running = True
            self._policies = tuple(leg.policy(leg.curve.label) for leg in legs)
            self._event(
                None, f"race: {', '.join(leg.label for leg in plan.legs)}, {plan.budget} episodes each"
            )
            self._touch()

    def _connect_rig_requested(self) -> None:
        """Connect to the rig as ``_rig_request`` asks and hand it to the trainer once it has answered (see
        ``connect_rig``), unless a later choice of backend or a new run replaced the request meanwhile."""
        with self._changed:
            request, current = self._rig_request, self._worker.current
            if request is not None and current is None:
                self._rig_request, self._rig = None, rig_link.NOT_CONNECTED
                self._event(None, "no run to connect the rig to: press Reset")
                self._touch()
            if request is None or current is None:
                return
            target = self._desired.replace(**request)
        result = rig_link.attempt(current.trainer, target)
        with self._changed:
            wanted = self._rig_request is request
            if wanted:
                self._rig_request, self._rig = None, result.line
                if result.backend is None:
                    self._event(current.trainer.iteration, result.event)
                else:
                    self._desired = self._desired.replace(**request)
                self._touch()
        if result.backend is None:
            return
        if not wanted:
            result.backend.close()
            return
        current.trainer.switch_backend(result.backend, target)
        with self._changed:
            self._describe_rig(current.trainer.backend)
            self._event(current.trainer.iteration, f"{self._rig}; the next iteration uses it")
            self._touch()

    def _save(self, target: Path) -> None:
        self._worker.save(target)
        with self._changed:
            self._event(self._worker.current.trainer.iteration, f"saved the run to {target}")
            self._touch()

    def _load(self, source: Path) -> None:
        with self._changed:
            number = self._next_number()
        try:
            run = self._worker.load(source, number)
        except RunStartError as failure:
            self._keep_previous(failure)
            return
        with self._changed:
            self._desired = run.trainer.config
            self._sigma_norm = sigma_norm_of(run.trainer.config)
        event = f"loaded {source} at iteration {run.trainer.iteration}; continuing in {run.curve.path}"
        self._publish_new_run(run, f"resumed {run.curve.label}", event)

    def _keep_previous(self, failure: RunStartError) -> None:
        """A new run failed to start: show why and go on with the current run's settings."""
        current = self._worker.current
        if current is None:
            raise failure.error  # nothing to keep: the thread reports it and pauses
        kept = f"run #{current.number} carries on"
        if failure.released:
            kept += ", but its rig connection was handed over and is closed: press Connect"
        with self._changed:
            self._cancel_race(self._worker.current)
            self._desired = current.trainer.config.replace(iterations=MAX_ITERATIONS)
            self._sigma_norm = sigma_norm_of(self._desired)
            if isinstance(failure.error, RigError):
                self._rig = rig_link.error_line(
                    failure.error, None if failure.released else current.trainer.backend
                )
            self._event(current.trainer.iteration, f"the new run could not start ({failure}); {kept}")
            self._touch()

    # Helpers (called with the condition held) -------------------------------------------------------

    def _queue(self, command: Callable[[], None]) -> None:
        """Queue ``command`` for the training thread, once."""
        if command not in self._commands:
            self._commands.append(command)

    def _current_config(self) -> TrainConfig | None:
        current = self._worker.current
        return current.trainer.live.snapshot()[0] if current is not None else None

    def _next_number(self) -> int:
        self._runs_made += 1
        return self._runs_made

    def _write_live(self) -> None:
        """The desired settings to the live configuration, for the trainer's next iteration."""
        desired = {f.name: getattr(self._desired, f.name) for f in fields(TrainConfig)}
        self._worker.current.trainer.live.update(
            **{name: value for name, value in desired.items() if name not in NEW_RUN_FIELDS}
        )

    def _cancel_rig_request(self) -> None:
        if self._rig_request is not None:
            self._rig_request = None
            self._rig = rig_link.status_line(self._rig_backend)
