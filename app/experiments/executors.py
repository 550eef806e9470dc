"""Where a sweep's runs execute: in this process, over local worker processes, or as Ray tasks.

Every run is seeded and deterministic and writes only its own run directory, so the executor changes the
wall time, never the results. A run that raises is reported as a failure and the sweep goes on. A run
whose worker process dies (killed, out of memory) starts again, up to ``retries`` times, and resumes from
its checkpoint; the other runs go on undisturbed. Running the sweep again resumes it the same way:
finished runs are skipped, partial ones continue from their checkpoints.
"""

from __future__ import annotations

import importlib.util
import multiprocessing
import os
import traceback
from collections import Counter, deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, Protocol

from app.compile_cache import active_cache_directory, use_cache_directory
from app.errors import ConfigError
from app.experiments.runs import RunOutcome, RunSpec, execute_run
from optimizers.hyperparameters import require_count
from sims.reality.pools import POOL_KINDS, PoolSettings, usable_cores
from sims.reality.pools.ray import MISSING_RAY

Executor = Literal["local", "ray"]
EXECUTORS: tuple[Executor, ...] = ("local", "ray")
DEFAULT_RETRIES = 2
SINGLE_THREAD_FLAG = "--xla_cpu_multi_thread_eigen=false"


@dataclass(frozen=True)
class Execution:
    """How a sweep runs: ``jobs`` runs at a time on ``executor`` (Ray: a local instance, or the cluster at
    ``ray_address``); a run whose worker died starts again up to ``retries`` times."""

    jobs: int = 1
    executor: Executor = "local"
    ray_address: str | None = None
    retries: int = DEFAULT_RETRIES
    episode_pool: str = "process"
    """Where each run's reality episodes go: its own worker processes, or Ray tasks (``PoolSettings``)."""
    workers: int | None = None
    """Worker processes (or Ray CPUs) per run for its reality episodes (default: its share of the cores)."""

    def __post_init__(self) -> None:
        try:
            require_count("--jobs", self.jobs)
            require_count("--retries", self.retries, minimum=0)
            if self.workers is not None:
                require_count("--workers", self.workers)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        if self.executor not in EXECUTORS:
            raise ConfigError(f"--executor {self.executor!r} is unknown; executors: {', '.join(EXECUTORS)}")
        if self.ray_address is not None and self.executor != "ray":
            raise ConfigError(f"--ray-address {self.ray_address} needs --executor ray")
        if self.episode_pool not in POOL_KINDS:
            raise ConfigError(
                f"--episode-pool {self.episode_pool!r} is invalid: must be one of {', '.join(POOL_KINDS)}"
            )
        wants_ray = [
            flag
            for flag, value in (("--executor", self.executor), ("--episode-pool", self.episode_pool))
            if value == "ray"
        ]
        if wants_ray and importlib.util.find_spec("ray") is None:
            raise ConfigError(f"{wants_ray[0]} ray: {MISSING_RAY}")

    def pool(self, cores: int | None) -> PoolSettings:
        """The reality episodes' pool of one run that has ``cores`` cores (None: all of them)."""
        return PoolSettings(self.episode_pool, self.workers or cores, ray_address=self.ray_address)

    @property
    def where(self) -> str:
        if self.executor == "ray":
            return f"Ray ({self.ray_address or 'local instance'}), {self.jobs} at a time"
        if self.jobs == 1:
            return "this process"
        return f"{self.jobs} processes"


@dataclass(frozen=True)
class RunFailure:
    spec: RunSpec
    error: str


@dataclass(frozen=True)
class RunRetry:
    """``spec``'s worker died (``error``); it starts again, the ``attempt``-th retry, from its checkpoint."""

    spec: RunSpec
    attempt: int
    error: str


@dataclass(frozen=True)
class WorkerDied:
    """What a run ended with when the process running it died: no result, only why."""

    error: str


Report = Callable[[RunOutcome | RunFailure | RunRetry], None]
Execute = Callable[[RunSpec], RunOutcome]


def run_all(
    specs: Sequence[RunSpec], execution: Execution, report: Report, *, execute: Execute = execute_run
) -> list[RunOutcome | RunFailure]:
    """Run ``specs`` as ``execution`` says, each through ``execute``; ``report`` hears of each retry and of
    each run as it ends, in finishing order. A run executed in this process (``jobs`` 1, or a single run
    on the local executor) is not retried: its crash is this process's, and rerunning resumes it."""
    if execution.executor == "ray":
        return _run_on_ray(specs, execution, report, execute)
    if execution.jobs == 1 or len(specs) <= 1:
        results = []
        for spec in specs:
            results.append(_attempt(execute, replace(spec, pool=execution.pool(None))))
            report(results[-1])
        return results
    cores = max(1, usable_cores() // execution.jobs)
    specs = [replace(spec, pool=execution.pool(cores)) for spec in specs]
    with _ProcessSlots(cores, execute) as workers:
        return _drive(specs, workers, execution, report)


class _Workers(Protocol):
    busy: int

    def submit(self, spec: RunSpec) -> None: ...

    def next_finished(self) -> tuple[RunSpec, RunOutcome | RunFailure | WorkerDied]: ...


def _drive(
    specs: Sequence[RunSpec], workers: _Workers, execution: Execution, report: Report
) -> list[RunOutcome | RunFailure]:
    """Keep ``execution.jobs`` runs in flight; a run whose worker died goes first in line again."""
    waiting = deque(specs)
    deaths: Counter[Path] = Counter()
    results: list[RunOutcome | RunFailure] = []
    while waiting or workers.busy:
        while waiting and workers.busy < execution.jobs:
            workers.submit(waiting.popleft())
        spec, result = workers.next_finished()
        if isinstance(result, WorkerDied):
            deaths[spec.directory] += 1
            if deaths[spec.directory] <= execution.retries:
                report(RunRetry(spec, deaths[spec.directory], result.error))
                waiting.appendleft(spec)
                continue
            result = RunFailure(spec, f"{result.error} (worker died {deaths[spec.directory]} times)")
        results.append(result)
        report(result)
    return results


class _ProcessSlots:
    """``jobs`` pools of one spawned process each: a worker that dies breaks only its own pool, so the run
    it held is known, the others keep running, and a fresh process replaces it."""

    def __init__(self, cores: int, execute: Execute):
        self.busy = 0
        self._cores = cores
        self._cache = active_cache_directory()  # the command's; None when it caches nothing
        self._execute = execute
        self._context = multiprocessing.get_context("spawn")
        self._idle: list[ProcessPoolExecutor] = []
        self._running: dict[Future, tuple[RunSpec, ProcessPoolExecutor]] = {}

    def submit(self, spec: RunSpec) -> None:
        pool = self._idle.pop() if self._idle else self._new_pool()
        self._running[pool.submit(_attempt, self._execute, spec)] = (spec, pool)
        self.busy += 1

    def next_finished(self) -> tuple[RunSpec, RunOutcome | RunFailure | WorkerDied]:
        done, _ = wait(self._running, return_when=FIRST_COMPLETED)
        future = next(iter(done))
        spec, pool = self._running.pop(future)
        self.busy -= 1
        try:
            result = future.result()
        except BrokenProcessPool:
            pool.shutdown(wait=True)
            return spec, WorkerDied("its worker process died (killed, out of memory, or crashed)")
        except Exception as error:  # the run's result could not come back (pickling)
            result = RunFailure(spec, f"{type(error).__name__}: {error}")
        self._idle.append(pool)
        return spec, result

    def __enter__(self) -> _ProcessSlots:
        return self

    def __exit__(self, *exc_info: object) -> None:
        for pool in [*self._idle, *(pool for _, pool in self._running.values())]:
            pool.shutdown(wait=True, cancel_futures=True)

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=1,
            mp_context=self._context,
            initializer=_prepare_worker,
            initargs=(self._cores, self._cache),
        )


class _RayTasks:
    """Runs as Ray tasks of one CPU each; Ray's own retries are off so that every restart is counted."""

    def __init__(self, cores: int, execute: Execute):
        import ray

        self.busy = 0
        self._ray = ray
        self._cores = cores
        self._cache = active_cache_directory()  # the command's; None when it caches nothing
        self._execute = execute
        self._task = ray.remote(num_cpus=1, max_retries=0)(_attempt_in_worker)
        self._running: dict[object, RunSpec] = {}

    def submit(self, spec: RunSpec) -> None:
        self._running[self._task.remote(self._execute, spec, self._cores, self._cache)] = spec
        self.busy += 1

    def next_finished(self) -> tuple[RunSpec, RunOutcome | RunFailure | WorkerDied]:
        (ready,), _ = self._ray.wait(list(self._running), num_returns=1)
        spec = self._running.pop(ready)
        self.busy -= 1
        exceptions = self._ray.exceptions
        try:
            return spec, self._ray.get(ready)
        except exceptions.RayTaskError as error:  # the task itself raised: it would raise again
            return spec, RunFailure(spec, _first_line(error.cause or error))
        except exceptions.RayError as error:  # its worker or node died, or Ray killed it for memory
            return spec, WorkerDied(_first_line(error))

    def __enter__(self) -> _RayTasks:
        return self

    def __exit__(self, *exc_info: object) -> None:
        for ref in self._running:
            self._ray.cancel(ref, force=True)


def _run_on_ray(
    specs: Sequence[RunSpec], execution: Execution, report: Report, execute: Execute
) -> list[RunOutcome | RunFailure]:
    from sims.reality.pools.ray import start_ray

    started = start_ray(execution.ray_address, cpus=execution.jobs)
    # On a local instance the runs share this machine's cores as on the local executor; on a cluster each
    # run has the one CPU its task reserved.
    cores = max(1, usable_cores() // execution.jobs) if execution.ray_address is None else 1
    specs = [replace(spec, pool=execution.pool(cores)) for spec in specs]
    try:
        with _RayTasks(cores, execute) as workers:
            return _drive(specs, workers, execution, report)
    finally:
        if started:
            import ray

            ray.shutdown()


def _attempt(execute: Execute, spec: RunSpec) -> RunOutcome | RunFailure:
    try:
        return execute(spec)
    except Exception as error:
        return RunFailure(spec, _first_line(error))


def _attempt_in_worker(
    execute: Execute, spec: RunSpec, cores: int, cache: str | None
) -> RunOutcome | RunFailure:
    _prepare_worker(cores, cache)
    return _attempt(execute, spec)


def _prepare_worker(cores: int, cache: str | None) -> None:
    """A worker's set-up before its run: its share of the cores, and the command's compilation cache (a
    sweep's runs compile the same programs: each worker would otherwise compile them all again)."""
    _share_cores(cores)
    if cache is not None:
        use_cache_directory(cache)


def _first_line(error: BaseException) -> str:
    return traceback.format_exception_only(type(error), error)[-1].strip()


def _share_cores(cores: int) -> None:
    """Give a worker its share of XLA's CPU threads (only before JAX starts in that process); its reality
    model's pool has the same share through the spec's ``PoolSettings``."""
    flags = os.environ.get("XLA_FLAGS", "")
    if cores == 1 and SINGLE_THREAD_FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {SINGLE_THREAD_FLAG}".strip()
