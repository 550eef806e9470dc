"""The runs of a dashboard session: their curves for the plots, and their directories under ``--runs-dir``
(one per run, written by the trainer, so what was shown can be resumed or analysed later)."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from app.config import TrainConfig
from app.dashboard.choices import describe_change
from app.errors import ConfigError
from app.run_dir import CONFIG_FILE

SAVE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
LISTED_RUNS = 40


SMOOTHING_WINDOW = 15  # iterations in the running median


@dataclass(frozen=True)
class Marker:
    """A live change on a curve: drawn where its first iteration starts, labelled ``text, it N``."""

    iteration: int
    episodes: int  # the episodes spent before that iteration: the x where the change begins
    text: str  # what changed, as the events box says it ("α 0.544 → 1")
    backend: bool  # the evaluation backend changed (best costs are kept per backend)


@dataclass
class RunCurve:
    """What the plots need of one run: per iteration its episodes, centroid cost, its running median,
    the evaluation backend, the surrogate cosine and its running mean; the live changes; the latest
    search plane; and n, the policy's parameter count (for the cosine's chance level).

    The median is the bold curve: at P = 1 one centroid evaluation on the reality model jumps between
    about 3 and 18, and a median of the last ``SMOOTHING_WINDOW`` costs ignores such single outliers where
    a mean would smear each one over the window. It is causal (only earlier costs), so points are only
    ever appended, and it restarts at every change, so the curve after a marker shows the new settings
    alone instead of averaging them with the old ones for a window. The cosine's running *mean* (over
    the same window, restarting at the same changes) is its bold curve: a cosine is bounded, so there
    are no outliers to ignore, and its mean is the average agreement the plot is read for.
    """

    number: int
    label: str  # the legend: the run and the settings in effect (``relabel``)
    env_label: str
    path: Path
    iterations: list[int] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)
    costs: list[float] = field(default_factory=list)
    cosines: list[float | None] = field(default_factory=list)
    medians: list[float] = field(default_factory=list)
    cosine_means: list[float] = field(default_factory=list)  # nan where the window holds no cosine
    backends: list[str] = field(default_factory=list)
    markers: list[Marker] = field(default_factory=list)
    plane: dict | None = None  # the newest iteration's search plane (``optimizers.plane``)
    tag: str = ""  # what the label's run number is followed by (a loaded run's name)
    parameters: int = 0  # n, the policy's parameter count (0: not known)
    _window_start: int = 0  # index of the first cost the running median looks at

    def append(self, record: dict) -> None:
        self.iterations.append(int(record["iteration"]))
        self.episodes.append(int(record["episodes"]))
        cost = record["cost"]
        self.costs.append(float(cost) if cost is not None else math.nan)
        self.cosines.append(record.get("surrogate_cosine"))
        self.backends.append(str(record.get("backend", "")))
        self.plane = record.get("plane")
        self.medians.append(self._median_at(len(self.costs) - 1))
        self.cosine_means.append(self._cosine_mean_at(len(self.costs) - 1))

    def mark(self, text: str, *, backend: bool) -> None:
        """The last appended iteration is the first with changed settings (``text``): a marker, and the
        running median starts afresh there."""
        index = len(self.costs) - 1
        before = self.episodes[index - 1] if index > 0 else 0
        self.markers.append(Marker(self.iterations[index], before, text, backend))
        self._window_start = index
        self.medians[index] = self._median_at(index)
        self.cosine_means[index] = self._cosine_mean_at(index)

    def best_by_backend(self) -> dict[str, float]:
        """The lowest centroid cost measured on each evaluation backend (costs of different backends are
        different measurements: the rig's best is not the model's)."""
        best: dict[str, float] = {}
        for backend, cost in zip(self.backends, self.costs, strict=True):
            if math.isfinite(cost) and cost < best.get(backend, math.inf):
                best[backend] = cost
        return best

    def _window(self, index: int) -> slice:
        """The iterations the running statistics at ``index`` look at: the last ``SMOOTHING_WINDOW``,
        none before the latest change."""
        return slice(max(self._window_start, index - SMOOTHING_WINDOW + 1), index + 1)

    def _median_at(self, index: int) -> float:
        window = sorted(cost for cost in self.costs[self._window(index)] if math.isfinite(cost))
        if not window:
            return math.nan
        middle = len(window) // 2
        return window[middle] if len(window) % 2 else (window[middle - 1] + window[middle]) / 2

    def _cosine_mean_at(self, index: int) -> float:
        window = [cosine for cosine in self.cosines[self._window(index)] if cosine is not None]
        return math.fsum(window) / len(window) if window else math.nan

    def copy(self) -> RunCurve:
        return dataclasses.replace(
            self,
            iterations=list(self.iterations),
            episodes=list(self.episodes),
            costs=list(self.costs),
            cosines=list(self.cosines),
            medians=list(self.medians),
            cosine_means=list(self.cosine_means),
            backends=list(self.backends),
            markers=list(self.markers),
        )


def logged_changes(previous: dict | None, record: dict) -> str:
    """The logged settings ``record`` changed from ``previous`` (for a loaded run's markers)."""
    if previous is None:
        return ""
    from app.trainer import SETTINGS_LOGGED

    names = [*SETTINGS_LOGGED, "backend"]
    return ", ".join(
        describe_change(name, previous.get(name), record.get(name))
        for name in names
        if previous.get(name) != record.get(name)
    )


def new_run_path(runs_dir: Path, number: int, config: TrainConfig) -> Path:
    """A fresh directory name: session-local number, environment, algorithm, seed and time."""
    environment = "pendulum" if config.env == "pendulum" else config.robot
    stem = f"{time.strftime('%Y%m%d-%H%M%S')}-{number:03d}-{environment}-{config.algo}-seed{config.seed}"
    return _unused(runs_dir / stem)


def save_path(runs_dir: Path, name: str) -> Path:
    """Where ``Save run`` copies the current run; ``ConfigError`` with the reason if ``name`` is unusable."""
    if not SAVE_NAME.fullmatch(name):
        raise ConfigError(
            f"run name {name!r} is invalid: use 1-128 letters, digits, '.', '_' or '-', starting with a "
            "letter or digit"
        )
    target = Path(runs_dir) / name
    if target.exists():
        raise ConfigError(f"{target} already exists: choose another name")
    return target


def loadable_runs(runs_dir: Path) -> tuple[list[str], list[str]]:
    """Names of the run directories under ``runs_dir`` that Load accepts, newest first, and the runs it
    skips because their names are not plain (not UTF-8, spaces, ...: a browser message cannot carry every
    byte string), spelled as Python writes their bytes."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        return [], []
    runs, skipped = [], []
    for path in runs_dir.iterdir():
        if not (path / CONFIG_FILE).is_file():
            continue
        if SAVE_NAME.fullmatch(path.name) and path.name.isascii():
            runs.append(path)
        else:
            skipped.append(repr(os.fsencode(path.name)))
    runs.sort(key=lambda path: path.stat().st_mtime, reverse=True)
    return [path.name for path in runs[:LISTED_RUNS]], sorted(skipped)


def load_source(runs_dir: Path, name: str) -> Path:
    """The run directory ``name`` under ``runs_dir``: a GUI message could carry any string, so the name
    must be a plain directory name there, never a path elsewhere."""
    if not SAVE_NAME.fullmatch(name) or not (Path(runs_dir) / name / CONFIG_FILE).is_file():
        raise ConfigError(f"{name!r} is not a run directory under {runs_dir}")
    return Path(runs_dir) / name


def copy_run(source: Path, target: Path) -> None:
    """Copy a run directory (between iterations, so its log and checkpoint agree)."""
    shutil.copytree(source, target)


def resumed_path(runs_dir: Path, source: Path) -> Path:
    """Where a loaded run continues: a copy, so that the saved run stays as it was saved."""
    return _unused(Path(runs_dir) / f"{source.name}-resumed-{time.strftime('%Y%m%d-%H%M%S')}")


def _unused(path: Path) -> Path:
    candidate, suffix = path, 1
    while candidate.exists():
        suffix += 1
        candidate = path.with_name(f"{path.name}-{suffix}")
    return candidate
