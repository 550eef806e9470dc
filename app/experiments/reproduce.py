"""``ges-drs reproduce pendulum|mass-spring``: every method over the seeds, then the summary, the table
and the figures under ``--out``. Rerunning the same command resumes: finished runs are skipped.

Sim-only methods train on the DRS and are then deployed (``app.experiments.runs``); pretrained methods
run after the sim-only run of their seed, from its final θ (``app.experiments.sweep.stages``)."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from app.errors import ConfigError
from app.experiments.protocol import Experiment, get_experiment
from app.experiments.runs import Deployment, RunSpec, finished_runs
from app.experiments.summary import summarize
from app.experiments.sweep import SweepOptions, run_with_progress
from app.experiments.table import markdown_table
from optimizers.hyperparameters import require_count

SUMMARY_FILE = "summary.json"
TABLE_FILE = "results.md"
FIGURE_STEM = "learning_curves"
RIG_FIGURE_STEM = "rig_cost_curves"


@dataclass(frozen=True)
class ReproduceCommand(SweepOptions):
    """Rerun one of the paper's comparisons: each method over the seeds, with the tuned settings."""

    seeds: int | None = None
    """Evaluation seeds 0 .. seeds-1 per method (default: the experiment's, 10 for the pendulum, 5 for
    mass-spring)."""
    gap: float | None = None
    """Pendulum: evaluate (and deploy) at this sim-to-real gap instead of the tuned 1.0 (e.g. 2)."""
    budget: int | None = None
    """Episode budget per run (default: the experiment's; GD's iteration cap scales with it)."""
    out: Path | None = None
    """Output folder (default: results/<experiment>); run directories go to <out>/runs/<method>/seed<k>."""
    quick: bool = False
    """A short check: 2 seeds and a reduced budget (overrides --seeds and --budget)."""
    methods: tuple[str, ...] = ()
    """Only these methods (default: all of the experiment's)."""
    summary_only: bool = False
    """Run nothing: summarise the runs already finished under --out (while a long sweep is still going)."""

    def __post_init__(self) -> None:
        try:
            if self.seeds is not None:
                require_count("--seeds", self.seeds)
            if self.budget is not None:
                require_count("--budget", self.budget)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        _ = self.execution  # validates the executor's flags


def run_pendulum(command: ReproduceCommand) -> int:
    return reproduce(get_experiment("pendulum"), command)


def run_mass_spring(command: ReproduceCommand) -> int:
    return reproduce(get_experiment("mass-spring"), command)


def plan(experiment: Experiment, command: ReproduceCommand) -> tuple[list[RunSpec], int, Path]:
    """The runs of ``command``, the budget they share, and the output folder. A pretrained method brings
    the sim-only method it starts from."""
    unknown = [method for method in command.methods if method not in experiment.methods]
    if unknown:
        raise ConfigError(
            f"--methods {', '.join(unknown)} unknown for {experiment.name}; "
            f"methods: {', '.join(experiment.methods)}"
        )
    if command.gap is not None and experiment.name != "pendulum":
        raise ConfigError(
            f"--gap = {command.gap!r} is invalid for {experiment.name}: only the pendulum has a gap"
        )
    methods = list(command.methods or experiment.methods)
    methods += [source for m in methods if (source := experiment.pretrained.get(m)) and source not in methods]
    seeds = experiment.quick_seeds if command.quick else (command.seeds or experiment.seeds)
    budget = experiment.quick_budget if command.quick else (command.budget or experiment.budget)
    out = command.out or Path("results") / experiment.name
    specs = [
        run_spec(experiment, method, seed, budget, out, command.gap)
        for seed in range(seeds)
        for method in methods
    ]
    return specs, budget, out


def run_directory(out: Path, method: str, seed: int) -> Path:
    return out / "runs" / method / f"seed{seed}"


def run_spec(
    experiment: Experiment, method: str, seed: int, budget: int, out: Path, gap: float | None
) -> RunSpec:
    """One run of the reproduction: its configuration, deployment (sim-only) or starting run (pretrained)."""
    at_gap = {} if gap is None else {"gap": gap}
    config = experiment.config(method, seed, budget).replace(**at_gap)
    deploy = None
    if method in experiment.sim_only:
        deploy = Deployment(experiment.deployment(method, seed).replace(**at_gap), experiment.deploy_episodes)
    if method in experiment.pretrained:
        config = config.replace(init_from=str(run_directory(out, experiment.pretrained[method], seed)))
    return RunSpec(method, seed, config, run_directory(out, method, seed), deploy)


def reproduce(experiment: Experiment, command: ReproduceCommand) -> int:
    prog = f"ges-drs reproduce {experiment.name}"
    try:
        specs, budget, out = plan(experiment, command)
    except ConfigError as error:
        print(f"{prog}: {error}", file=sys.stderr)
        return 2
    print(f"{prog}: {len(specs)} runs, budget {budget} episodes, output {out}", file=sys.stderr)
    if command.summary_only:
        outcomes, failures = finished_runs(specs), []
        missing = len(specs) - len(outcomes)
        print(f"{prog}: summarising {len(outcomes)} finished runs ({missing} not finished)", file=sys.stderr)
    else:
        outcomes, failures = run_with_progress(specs, command.execution)
    for failure in failures:
        print(f"{prog}: {failure.spec.label} failed: {failure.error}", file=sys.stderr)
    runs: dict[str, dict[int, list[dict]]] = {}
    deployments: dict[str, dict[int, dict]] = {}
    for outcome in sorted(outcomes, key=lambda outcome: (outcome.spec.method, outcome.spec.seed)):
        if outcome.deployed is not None:
            deployments.setdefault(outcome.spec.method, {})[outcome.spec.seed] = outcome.deployed
        else:
            runs.setdefault(outcome.spec.method, {})[outcome.spec.seed] = outcome.rows
    if not runs and not deployments:
        print(f"{prog}: no run finished; nothing to summarise", file=sys.stderr)
        return 1
    ordered = {method: runs[method] for method in experiment.methods if method in runs}
    ordered_deployments = {
        method: deployments[method] for method in experiment.methods if method in deployments
    }
    summary = summarize(experiment, ordered, budget, ordered_deployments)
    problems = write_outputs(experiment, summary, out)
    print(markdown_table(experiment, summary))
    for problem in problems:
        print(f"{prog}: {problem}", file=sys.stderr)
    figures = f"{out / FIGURE_STEM}.html/.png" + (
        f", {out / RIG_FIGURE_STEM}.html/.png" if experiment.rig_threshold is not None else ""
    )
    print(f"{prog}: wrote {out / SUMMARY_FILE}, {out / TABLE_FILE}, {figures}", file=sys.stderr)
    if failures:
        print(f"{prog}: {len(failures)} runs failed; run the same command again to resume", file=sys.stderr)
        return 1
    return 0


def write_outputs(experiment: Experiment, summary: dict, out: Path) -> list[str]:
    """summary.json, results.md and the figures (the rig cost's too, where there is one); returns the
    problems of the figures, if any."""
    from app.experiments.figures import learning_curves, write_figures

    out.mkdir(parents=True, exist_ok=True)
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=1) + "\n")
    (out / TABLE_FILE).write_text(markdown_table(experiment, summary))
    figures = {out / FIGURE_STEM: learning_curves(summary, experiment.cost_label)}
    if experiment.rig_threshold is not None:
        figures[out / RIG_FIGURE_STEM] = learning_curves(
            summary, experiment.rig_cost_label, metric="rig_cost"
        )
    return write_figures(figures)
