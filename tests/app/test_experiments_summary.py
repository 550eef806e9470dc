"""Summaries from run logs: the sustained threshold rule and the first crossing, exact budgets, medians
and quartiles with misses, the rig cost beside the cost, the sim-only references, the claims and the
table; and the tuner's choice of tuning seeds and its record of budgets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.config import TrainConfig
from app.experiments.protocol import MASS_SPRING, PENDULUM
from app.experiments.runs import RunSpec
from app.experiments.summary import (
    episodes_to,
    first_crossing,
    median_beyond,
    on_grid,
    quartiles_beyond,
    summarize,
)
from app.experiments.sweep import stages
from app.experiments.table import markdown_table
from app.experiments.tune import record_budget
from app.experiments.tuning_seeds import choose_tuning_seeds, saturated_share
from tests.support import rows_of


def test_the_first_crossing_counts_a_brief_dip_and_the_sustained_rule_does_not():
    # One seed of issue 15: 3.58 at 18 episodes, back up, then down to stay.
    rows = rows_of([17.0, 3.5, 17.9, 18.0, 2.9, 2.8, 2.9, 2.7, 3.1, 2.6, 2.5, 2.4, 2.3])
    assert first_crossing(rows, 3.58) == 10
    assert episodes_to(rows, 3.58) == 25  # the first of five in a row at or below it
    assert first_crossing(rows, 3.0) == 25 and episodes_to(rows, 3.0) is None  # 4 in a row, then 3.1, 4
    assert episodes_to(rows, 3.1) == 25
    longer = rows_of([17.0, 3.5, 17.9, 18.0, 2.9, 2.8, 2.9, 2.7, 3.1, 2.6, 2.5, 2.4, 2.3, 2.2])
    assert episodes_to(longer, 3.0) == 50  # the fifth in a row arrives: counted from the first of them
    assert episodes_to(rows_of([None, 0.5, 0.5, 0.5, 0.5, 0.5]), 1.0) == 10  # a failed measurement breaks it
    assert episodes_to(rows_of([0.5, 0.5, None, 0.5, 0.5, 0.5, 0.5]), 1.0) is None
    assert episodes_to(rows_of([0.5, 0.5]), 1.0, sustain=2) == 5


def test_curve_on_grid_holds_the_latest_measurement_and_stops_at_the_run_end():
    rows = rows_of([4.0, 2.0, 1.0])
    values = on_grid(rows, np.array([0.0, 4.0, 9.0, 10.0, 15.0, 16.0]))
    np.testing.assert_array_equal(values[:5], [4.0, 4.0, 4.0, 2.0, 1.0])
    assert math.isnan(values[5])


def test_medians_and_quartiles_count_a_miss_as_beyond_the_budget():
    assert median_beyond([100, 200, None], 500) == 200
    assert median_beyond([100, None, None], 500) is None
    assert median_beyond([None], 500) is None
    assert quartiles_beyond([100, 200, 300, 400, 500], 500) == [200, 400]
    assert quartiles_beyond([100, 200, 300, None, None], 500) == [200, None]
    assert quartiles_beyond([100, 200, 300, 400, None], 500) == [200, 400]


def five(cost: float) -> list[float]:
    return [cost] * 5


def pendulum_runs() -> dict:
    return {
        "guided": {
            0: rows_of([9.0, *five(2.9)], rig_costs=[9.0, *five(0.5)]),
            1: rows_of([9.0, 5.0, *five(2.5)]),
        },
        "vanilla": {0: rows_of([9.0] * 5 + five(2.0)), 1: rows_of([9.0] * 10)},
        "cma": {0: rows_of([9.0] * 10), 1: rows_of([9.0] * 10)},
        "guided_alpha1": {0: rows_of([9.0] * 10), 1: rows_of([9.0, *five(2.0)])},
        "guided_pretrained": {0: rows_of([2.5, *five(2.2)]), 1: rows_of([2.5, *five(2.1)])},
    }


def deployment(cost: float) -> dict:
    return {
        "backend": "reality",
        "gap": 1.0,
        "episodes": 10,
        "drs_cost": cost - 0.2,
        "cost": cost,
        "rig_cost": 0.1,
        "wall_time": 20.0,
    }


def test_summary_structure_and_the_pendulum_claims():
    summary = summarize(
        PENDULUM, pendulum_runs(), budget=50, deployments={"gd_sim": {0: deployment(2.4), 1: deployment(2.6)}}
    )
    assert summary["threshold"] == 3.0 and summary["rig_threshold"] == 1.0 and summary["budget"] == 50
    assert "5 consecutive" in summary["rule"] and "2P + 1" in summary["episode_accounting"]
    guided = summary["methods"]["guided"]
    assert guided["episodes_to_threshold"] == [10, 15] and guided["reached"] == 2
    assert guided["first_crossing"] == [10, 15]
    assert guided["final_cost"] == [2.9, 2.5] and guided["final_cost_spread"]["median"] == pytest.approx(2.7)
    assert guided["iqr_episodes_to_threshold"] == [pytest.approx(11.25), pytest.approx(13.75)]
    assert guided["rig"]["episodes_to_threshold"] == [10, None] and guided["rig"]["final_cost"] == [0.5, None]
    assert summary["methods"]["vanilla"]["episodes_to_threshold"] == [30, None]
    assert summary["methods"]["cma"]["median_episodes_to_threshold"] is None
    reference = summary["references"]["gd_sim"]
    assert reference["cost"] == [2.4, 2.6] and reference["reached"] == 2 and reference["real_episodes"] == 0
    assert (
        reference["cost_spread"]["median"] == pytest.approx(2.5) and reference["drs_steps"] == 500
    )  # scaled with the budget, as GD's iterations
    claims = {check["claim"]: check["passed"] for check in summary["claims"]}
    assert claims == {
        "guided reaches the threshold in every seed": True,
        "guided's median episodes ≤ 1/3 of vanilla's": True,  # 12.5 against beyond the budget
        "guided's median episodes ≤ 1/3 of cma's": True,
        "guided's median episodes ≤ 1/3 of guided_alpha1's": True,
        "guided reaches the rig threshold in every seed": False,
        "guided's median episodes ≤ 1/3 of vanilla's (rig cost)": False,  # both beyond the budget
        "guided's median episodes ≤ 1/3 of cma's (rig cost)": False,
        "guided_pretrained ends below the deployed sim policy": True,  # 2.15 against 2.5
        "guided_pretrained ends below guided from scratch": True,
    }
    json.dumps(summary, allow_nan=False)
    table = markdown_table(PENDULUM, summary)
    assert "| guided | 2/2 | 12 [11–14] | 10, 15 | 12 |" in table and "| cma | 0/2 | — [—–—] |" in table
    assert "| gd_sim | 500 | reality gap 1, 10 episodes | 2/2 | 2.5 [2.45–2.55] |" in table


def test_rows_past_the_budget_are_not_counted():
    """Older runs spent past their budget; a crossing there (issue 15: one at 510 of 500) counts nothing."""
    runs = {"guided": {0: rows_of([9.0] * 9 + five(1.0))}}  # the five good rows end at 50 .. 70
    entry = summarize(PENDULUM, runs, budget=60)["methods"]["guided"]
    assert entry["episodes_to_threshold"] == [None] and entry["first_crossing"] == [50]
    assert entry["episodes"] == [60] and entry["iterations"] == [12]


def test_a_ratio_claim_fails_when_the_method_is_not_faster():
    runs = {"guided": {0: rows_of([9.0] * 4 + five(0.5))}, "vanilla": {0: rows_of([9.0] * 5 + five(0.5))}}
    claims = summarize(PENDULUM, runs, budget=50)["claims"]
    ratio = next(check for check in claims if check["claim"] == "guided's median episodes ≤ 1/3 of vanilla's")
    assert ratio["passed"] is False and "25 vs 30 episodes (ratio 0.83)" in ratio["measured"]


NAIVE = ([-0.45, -0.2], [-0.1, -0.3], [-0.4, -0.39])


def test_the_mass_spring_claims_judge_gd_by_its_median_final_loss():
    runs = {
        "guided": {0: rows_of(five(-0.4))},
        "guided_alpha1": {0: rows_of([0.0] * 4 + five(-0.4))},
        "vanilla": {0: rows_of([0.0] * 5)},
        # crosses the threshold on the way but ends above it: unsolved, as the paper says
        "gd_naive": {seed: rows_of(losses, per_iteration=1) for seed, losses in enumerate(NAIVE)},
        "gd_toi": {0: rows_of([-0.1, -0.4], per_iteration=1), 1: rows_of([-0.2, -0.39], per_iteration=1)},
    }
    claims = {
        c["claim"]: (c["passed"], c["measured"]) for c in summarize(MASS_SPRING, runs, budget=50)["claims"]
    }
    assert claims["guided's median episodes ≤ 1/2 of guided_alpha1's"] == (
        True,
        "5 vs 25 episodes (ratio 0.20)",
    )
    assert claims["gd_naive ends unsolved (median final loss)"] == (
        True,
        "median final -0.3 (threshold -0.385)",
    )
    assert claims["gd_toi ends solved (median final loss)"] == (
        True,
        "median final -0.395 (threshold -0.385)",
    )


def test_stages_put_a_run_after_the_one_it_starts_from(tmp_path):
    config = TrainConfig()
    source = RunSpec("gd_sim", 0, config, tmp_path / "gd_sim")
    follower = RunSpec(
        "guided_pretrained", 0, config.replace(init_from=str(source.directory)), tmp_path / "p"
    )
    alone = RunSpec("guided", 0, config, tmp_path / "guided")
    assert stages([follower, alone, source]) == [[alone, source], [follower]]
    outside = RunSpec("x", 0, config.replace(init_from=str(tmp_path / "elsewhere")), tmp_path / "x")
    assert stages([outside]) == [[outside]]  # a start outside the sweep is not waited for


def test_tuning_skips_the_pendulum_seed_whose_initial_policy_saturates():
    """Seed 1000's command is saturated in every step (‖∇f‖ = 1.27 against 3.5-210 for 1001-1011)."""
    template = PENDULUM.methods["vanilla"]
    assert saturated_share(template.replace(seed=1000)) == 1.0
    assert saturated_share(template.replace(seed=1001)) == 0.0
    choice = choose_tuning_seeds(template, 2)
    assert choice.accepted == [1001, 1002]
    assert choice.rejected == [{"seed": 1000, "saturated_share": 1.0}]
    assert all(saturated_share(template.replace(seed=seed)) == 0.0 for seed in range(PENDULUM.seeds))
    assert choose_tuning_seeds(MASS_SPRING.methods["vanilla"], 2).accepted == [1000, 1001]


def test_the_budget_record_lists_every_tuned_method_alike(tmp_path):
    for method, configurations in (("guided", 20), ("vanilla", 20)):
        report = {
            "experiment": "pendulum",
            "method": method,
            "configurations": configurations,
            "seeds": [1001, 1002],
            "rejected_seeds": [{"seed": 1000, "saturated_share": 1.0}],
            "budget": 500,
            "budget_unit": "episodes",
            "failed_runs": [],
        }
        record_budget(tmp_path, report)
    budgets = json.loads((tmp_path / "budgets.json").read_text())
    assert {entry["runs"] for entry in budgets.values()} == {40} and len(budgets) == 2
    table = (tmp_path / "budgets.md").read_text()
    assert "| pendulum | guided | 20 | 1001, 1002 | 1000 | 500 episodes | 40 | 0 |" in table


def test_a_band_with_undefined_ends_is_one_closed_polygon():
    """The spread of a method whose seeds stop early (or start later) is undefined there: the band covers
    only the episodes where both edges exist, so plotly draws it as one piece (None inside the polygon
    made it fill triangles across the whole plot)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    from app.experiments.figures import _band

    figure = make_subplots(rows=1, cols=2)
    episodes = [0, 10, 20, 30, 40]
    lower, upper = [None, 1.0, 2.0, 3.0, None], [None, 2.0, 3.0, 4.0, None]
    _band(figure, episodes, lower, upper, "#1f77b4", col=1, group="m")
    (trace,) = figure.data
    assert isinstance(trace, go.Scatter) and None not in trace.y and None not in trace.x
    assert list(trace.x) == [10, 20, 30, 30, 20, 10] and list(trace.y) == [2.0, 3.0, 4.0, 3.0, 2.0, 1.0]
