"""The race: Guided-ES, Vanilla-ES and CMA-ES side by side from the same θ0 and seed, each at its own tuned
settings from the reproduction protocol, with one episode budget for all, on the evaluation backend in
use. A frozen plan says what runs; ``next_leg`` keeps the legs level (the one furthest behind in episodes
goes next), so the three curves grow together on screen; ``result_card`` says who got where first, by the
reproduction's rule (a cost held for several measurements in a row, not one lucky evaluation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from app.config import TrainConfig
from app.dashboard.choices import ALGORITHM_LABELS, MAX_ITERATIONS, environment_label
from app.dashboard.runs import SMOOTHING_WINDOW, RunCurve
from app.experiments.protocol import MASS_SPRING, PENDULUM, SUSTAINED_MEASUREMENTS
from app.experiments.summary import episodes_to as sustained_episodes_to
from app.presets import preset

RACE_ALGORITHMS = ("guided", "vanilla", "cma")
RACE_COLORS = {"guided": (214, 39, 40), "vanilla": (31, 119, 180), "cma": (44, 160, 44)}
# Episodes per leg: the paper's pendulum budget; a tenth of the mass-spring one (a minute or two here).
RACE_BUDGETS = {"pendulum": 500, "mass-spring": 3_000}
CMA_MEAN_STEP = 1.0  # pycma's own mean step, for the robots' CMA-ES, which the protocol does not tune
RACE_NOTE = (
    "Race: Guided-ES, Vanilla-ES and CMA-ES side by side from the same θ0 and seed, each at its tuned "
    "settings from the reproduction (docs/results.md), with the same episode budget (the budget in Task, "
    f"or {RACE_BUDGETS['pendulum']} on the pendulum and {RACE_BUDGETS['mass-spring']:,} on a robot), on the "
    "evaluation in use. The legs take turns, the one with the fewest episodes first, so their curves grow "
    "together; a card at the end says how many episodes each needed to reach each cost."
)


@dataclass(frozen=True)
class RaceLeg:
    algo: str
    label: str
    color: tuple[int, int, int]
    config: TrainConfig


@dataclass(frozen=True)
class RacePlan:
    env_label: str
    budget: int
    thresholds: tuple[float, ...]
    legs: tuple[RaceLeg, ...]


@dataclass(frozen=True)
class RaceView:
    """What the plots and the result card show of a race: its plan, each leg's curve, and the card."""

    plan: RacePlan
    curves: tuple[RunCurve, ...]
    finished: bool
    card: str


def _tuned(config: TrainConfig) -> dict[str, TrainConfig]:
    """The tuned settings (``app.presets``) of each raced method for ``config``'s environment."""
    if config.env == "pendulum":
        return {algo: preset("pendulum", algo) for algo in RACE_ALGORITHMS}
    templates = {algo: preset("mass-spring", algo, config.robot) for algo in ("guided", "vanilla")}
    # No CMA-ES is tuned on the robots: it takes Vanilla-ES's tuned σ (both per coordinate) and P.
    templates["cma"] = templates["vanilla"].replace(algo="cma", lr=CMA_MEAN_STEP)
    return templates


def race_plan(config: TrainConfig) -> RacePlan:
    """The race for ``config``'s environment, seed and evaluation backend (``ConfigError`` on the rig:
    three legs cannot share one pendulum)."""
    from app.errors import ConfigError

    if config.evaluation_backend == "hardware":
        raise ConfigError(
            "the race needs three backends at once and the rig is one: choose the reality model"
        )
    budget = config.episodes_budget or RACE_BUDGETS[config.env]
    shared = {
        "seed": config.seed,
        "backend": config.evaluation_backend,
        "gap": config.gap,
        "episodes_budget": budget,
        "iterations": MAX_ITERATIONS,
        "cma_diagonal": config.env == "pendulum",
    }
    legs = tuple(
        RaceLeg(algo, ALGORITHM_LABELS[algo], RACE_COLORS[algo], template.replace(**shared))
        for algo, template in _tuned(config).items()
    )
    experiment = PENDULUM if config.env == "pendulum" else MASS_SPRING
    thresholds = tuple(sorted({experiment.threshold, *experiment.extra_thresholds}, reverse=True))
    return RacePlan(environment_label(config), budget, thresholds, legs)


def next_leg(episodes: Sequence[int], finished: Sequence[bool]) -> int | None:
    """The unfinished leg with the fewest episodes so far (the first of equals), None when all are done."""
    open_legs = [index for index, done in enumerate(finished) if not done]
    return min(open_legs, key=lambda index: (episodes[index], index)) if open_legs else None


def episodes_to(curve: RunCurve, threshold: float) -> int | None:
    """Episodes spent when the centroid's cost reached ``threshold`` to stay: the reproduction's rule
    (``app.experiments.summary.episodes_to``), the first of ``SUSTAINED_MEASUREMENTS`` measurements in a
    row at or below it. One lucky evaluation is no arrival: at P = 1 on the reality model a centroid
    measures anywhere between about 3 and 18."""
    rows = [{"episodes": e, "cost": cost} for e, cost in zip(curve.episodes, curve.costs, strict=True)]
    return sustained_episodes_to(rows, threshold)  # a failed (nan) measurement breaks a run there too


def final_median(curve: RunCurve) -> float:
    """Where the bold curve ends: the running median of the last measurements (nan before the first)."""
    return next((median for median in reversed(curve.medians) if math.isfinite(median)), math.nan)


def result_card(plan: RacePlan, curves: Sequence[RunCurve]) -> str:
    """Markdown: for each threshold, the episodes each method needed (fastest first); the final costs."""
    lines = [f"**Race result** · {plan.env_label} · {plan.budget} episodes each"]
    for threshold in plan.thresholds:
        reached = [
            (episodes_to(curve, threshold), leg.label) for leg, curve in zip(plan.legs, curves, strict=True)
        ]
        reached.sort(key=lambda item: (item[0] is None, item[0] or 0))
        parts = [
            f"{label} {episodes} episodes" if episodes is not None else f"{label} not within {plan.budget}"
            for episodes, label in reached
        ]
        lines.append(f"- cost ≤ {threshold:g}: " + ", ".join(parts))
    finals = [
        f"{leg.label} {final_median(curve):.4g}" if curve.costs else f"{leg.label} –"
        for leg, curve in zip(plan.legs, curves, strict=True)
    ]
    lines.append(f"- final cost (median of the last {SMOOTHING_WINDOW}): " + ", ".join(finals))
    lines.append(f"- reached: the first of {SUSTAINED_MEASUREMENTS} measurements in a row at or below it")
    return "\n".join(lines)
