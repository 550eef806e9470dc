"""The curves and the race in Chromium: ``ges-drs dashboard`` at its defaults in a subprocess, driven by
Playwright (``browser_support.py``). A live α change draws its labelled marker on the cost plot and
the legend names the settings in effect; Race runs the three legs to the same episode budget, on a plot of
its own with a finish line, and ends with the result card on the page.

The race runs at the defaults' full budget (500 episodes a leg on the reality model): about a minute of
CPU on a quiet 2-core machine, far more on a loaded one, hence the long timeout.
"""

from __future__ import annotations

import json
import re
import statistics

import pytest

from app.dashboard.choices import DASHBOARD_DEFAULTS as DEFAULTS
from app.dashboard.curves import NO_COSINE
from app.dashboard.race import RACE_BUDGETS, race_plan
from app.dashboard.runs import SMOOTHING_WINDOW
from app.run_dir import RunDirectory
from tests.dashboard.browser_support import (
    CHROMIUM,
    START_S,
    DashboardProcess,
    alpha_field,
    open_page,
    type_into,
)

RACE_S = 900.0

pytestmark = [
    pytest.mark.timeout(1500),
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Debian's chromium is not installed (.ci/run installs it)"
    ),
]


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory):
    process = DashboardProcess(tmp_path_factory.mktemp("runs"))
    yield process
    process.stop()


@pytest.fixture(scope="module")
def page(browser, dashboard):
    presenter = open_page(browser, dashboard.url)
    yield presenter
    presenter.close()


def test_a_live_alpha_change_draws_its_marker(page, dashboard):
    dashboard.wait_for_rows(lambda rows: len(rows) >= 2, timeout=START_S)
    type_into(alpha_field(page), "1")
    rows = dashboard.wait_for_rows(lambda rows: rows and rows[-1]["alpha"] == 1.0)
    first = next(row for row in rows if row["alpha"] == 1.0)["iteration"]
    # The marker, labelled with the change and the iteration it took effect at, on the cost plot and on
    # the cosine plot under it, which says why it has no more points.
    marker = page.get_by_text(f"α {DEFAULTS.alpha:g} → 1, it {first}", exact=True)
    marker.first.wait_for(timeout=30_000)
    page.get_by_text(NO_COSINE, exact=True).wait_for(timeout=30_000)
    assert marker.count() == 2
    # The header and the legend name the settings in effect, no longer the run's starting ones (the
    # events box keeps its history: "new run #1 ... α=0.544").
    page.get_by_text(re.compile(r"Training · training #1 Guided-ES · pendulum · reality · α=1 σ=")).wait_for()
    legend = page.locator(".legendtext").all_text_contents()
    assert legend and all("α=1 σ=" in entry for entry in legend), legend


def _race_paths(dashboard) -> list:
    """The three legs' logs: their directories are runs 2, 3 and 4."""
    return sorted(dashboard.runs_dir.glob("*-00[234]-pendulum-*/log.jsonl"))


def _race_logs(dashboard) -> dict[str, list[dict]]:
    """The three legs' log rows by algorithm."""
    logs = {}
    for path in _race_paths(dashboard):
        algo = path.parent.name.split("-pendulum-")[1].split("-seed")[0]
        logs[algo] = RunDirectory(path.parent).read_log()
    return logs


@pytest.mark.slow
def test_race_at_the_defaults_runs_all_three_legs_to_the_same_budget_and_shows_the_result_card(
    page, dashboard
):
    budget = RACE_BUDGETS["pendulum"]
    plan = race_plan(DEFAULTS)
    page.get_by_role("button", name="Race").click()
    page.get_by_text("Race under way").wait_for(timeout=120_000)
    page.get_by_text(f"finish: {budget} episodes").wait_for(timeout=30_000)
    page.get_by_text("Race result").wait_for(timeout=RACE_S * 1000)
    logs = _race_logs(dashboard)
    assert sorted(logs) == ["cma", "guided", "vanilla"]
    for algo, rows in logs.items():
        # Each leg ran every iteration that fits the budget (the trainer never starts one past it), so
        # what is left is less than one more iteration: the same budget for all.
        per_iteration = rows[-1]["episodes"] - rows[-2]["episodes"]
        assert budget - per_iteration < rows[-1]["episodes"] <= budget, algo
    configs = [json.loads((path.parent / "config.json").read_text()) for path in _race_paths(dashboard)]
    assert {config["seed"] for config in configs} == {DEFAULTS.seed}
    assert {config["episodes_budget"] for config in configs} == {budget}
    card = page.get_by_text(re.compile(r"^final cost \(median of the last 15\): ")).first.inner_text()
    for leg in plan.legs:
        # Where the bold curve ends: the median of the leg's last 15 centroid costs.
        final = statistics.median(row["cost"] for row in logs[leg.algo][-SMOOTHING_WINDOW:])
        assert f"{leg.label} {final:.4g}" in card
    for threshold in plan.thresholds:
        page.get_by_text(re.compile(rf"^cost ≤ {threshold:g}: ")).first.wait_for(timeout=10_000)
    assert page.get_by_text("Race under way").count() == 0  # the standings gave way to the card
