"""Running a list of runs with a progress display, shared by ``ges-drs reproduce`` and ``ges-drs tune``."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from app.experiments.executors import (
    DEFAULT_RETRIES,
    Execution,
    Executor,
    RunFailure,
    RunRetry,
    run_all,
)
from app.experiments.runs import RunOutcome, RunSpec, finished_runs
from app.progress import Progress
from sims.reality.pools import usable_cores


@dataclass(frozen=True)
class SweepOptions:
    """Where and how many runs execute at once: the flags ``reproduce`` and ``tune`` share."""

    jobs: int = usable_cores()
    """Runs executed side by side (default: one per core)."""
    executor: Executor = "local"
    """Where runs execute: local (worker processes on this machine) or ray (Ray tasks; docs/scaling.md)."""
    ray_address: str | None = None
    """The Ray cluster to run on, e.g. 127.0.0.1:6379 (with --executor ray; default: a local instance)."""
    retries: int = DEFAULT_RETRIES
    """Restarts of a run whose worker process died (killed, out of memory); it resumes from its checkpoint."""
    episode_pool: str = "process"
    """Where each run's reality episodes go: process (worker processes, the run's share of the cores) or ray
    (Ray tasks on the cluster the sweep runs on, --ray-address's, or a local instance)."""

    workers: int | None = None
    """Worker processes per run for its reality episodes (default: the run's share of the cores)."""

    @property
    def execution(self) -> Execution:
        return Execution(
            self.jobs, self.executor, self.ray_address, self.retries, self.episode_pool, self.workers
        )


def stages(specs: Sequence[RunSpec]) -> list[list[RunSpec]]:
    """``specs`` in the order their starts allow: a run that starts from another run's final θ
    (``RunSpec.starts_from``) comes in a later stage than that run; the others in the first."""
    remaining = list(specs)
    ordered: list[list[RunSpec]] = []
    while remaining:
        pending = {spec.directory for spec in remaining}
        ready = [spec for spec in remaining if spec.starts_from not in pending]
        if not ready:
            raise ValueError(f"runs start from each other in a circle: {[s.label for s in remaining]}")
        ordered.append(ready)
        remaining = [spec for spec in remaining if spec not in ready]
    return ordered


def run_with_progress(
    specs: Sequence[RunSpec],
    execution: Execution,
    better: Callable[[float, float], bool] = lambda a, b: a < b,
) -> tuple[list[RunOutcome], list[RunFailure]]:
    """Run ``specs``, stage by stage (``stages``); a run whose starting run failed fails without running,
    and one already finished (``finished_outcome``) is reported at once.
    The display shows runs done of all, failures, retries, the best centroid cost so far and an ETA."""
    progress = Progress(len(specs))
    started = time.perf_counter()
    outcomes: list[RunOutcome] = []
    failures: list[RunFailure] = []
    retries = 0
    best: tuple[float, str] = (math.nan, "")

    def report(event: RunOutcome | RunFailure | RunRetry) -> None:
        nonlocal best, retries
        if isinstance(event, RunRetry):
            retries += 1
        elif isinstance(event, RunFailure):
            failures.append(event)
        else:
            outcomes.append(event)
            costs = [row["cost"] for row in event.rows if row.get("cost") is not None]
            if costs:
                cost = min(costs)
                if math.isnan(best[0]) or better(cost, best[0]):
                    best = (cost, event.spec.label)
        done = len(outcomes) + len(failures)
        elapsed = time.perf_counter() - started
        eta = f"{elapsed / done * (len(specs) - done):.0f} s" if done else "?"
        status = f"runs, {len(failures)} failed, {retries} retried, best {best[0]:.4g} ({best[1]}), ETA {eta}"
        progress.update(done, status)

    progress.update(0, f"runs over {execution.where}")
    finished = finished_runs(specs)
    for outcome in finished:
        report(outcome)
    done = {outcome.spec.directory for outcome in finished}
    for stage in stages([spec for spec in specs if spec.directory not in done]):
        failed = {failure.spec.directory for failure in failures}
        for spec in stage:
            if spec.starts_from in failed:
                report(RunFailure(spec, f"the run it starts from, {spec.starts_from}, failed"))
        run_all([spec for spec in stage if spec.starts_from not in failed], execution, report)
    progress.close()
    return outcomes, failures
