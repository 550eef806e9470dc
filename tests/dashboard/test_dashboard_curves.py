"""The curves that carry the comparison, without a browser: the running median and its restarts, markers
at live changes with the settings in effect, best cost per backend, figures of bounded size, the
surrogate–ES cosine read like the costs, the race's plot and standings, and the search-plane figure."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from app.dashboard import TrainingSession
from app.dashboard.choices import DASHBOARD_DEFAULTS
from app.dashboard.curves import (
    BACKEND_MARKER_COLOR,
    NO_COSINE,
    POINTS,
    FigureJSON,
    Shown,
    cosine_figure,
    cost_figure,
    curve_traces,
    min_max_decimated,
)
from app.dashboard.plane_panel import plane_figure
from app.dashboard.plots import stats_markdown
from app.dashboard.race import RACE_COLORS, RaceView, episodes_to, final_median, race_plan, result_card
from app.dashboard.race_panel import hex_color, race_figure, standings_markdown
from app.dashboard.runs import SMOOTHING_WINDOW, RunCurve
from app.run_dir import RunDirectory
from app.tasks import make_task
from optimizers.plane import guided_sampling, search_plane

pytestmark = pytest.mark.timeout(180)

FAST = DASHBOARD_DEFAULTS.replace(backend="drs", pairs=2, surrogate="gradient")
WAIT_S = 120.0


def record(iteration: int, cost: float, *, episodes_per_iteration: int = 3, backend: str = "reality") -> dict:
    return {
        "iteration": iteration,
        "episodes": (iteration + 1) * episodes_per_iteration,
        "cost": cost,
        "surrogate_cosine": 0.1,
        "backend": backend,
    }


def curve_of(costs, number: int = 1, env_label: str = "pendulum", **options) -> RunCurve:
    curve = RunCurve(number, f"#{number}", env_label, Path("."))
    for iteration, cost in enumerate(costs):
        curve.append(record(iteration, cost, **options))
    return curve


def test_the_running_median_ignores_single_outliers_and_restarts_at_a_change():
    costs = [5.0] * 20
    costs[10] = 18.0  # one bad evaluation
    curve = curve_of(costs)
    assert curve.medians[10] == 5.0 and max(curve.medians) == 5.0
    curve.append(record(20, 1.0))
    curve.mark("α 0.544 → 1", backend=False)
    # After the marker the median sees the new settings' costs only: not averaged with the old ones.
    assert curve.medians[-1] == 1.0
    for iteration, cost in enumerate([1.0, 3.0, 1.0], start=21):
        curve.append(record(iteration, cost))
    assert curve.medians[-1] == 1.0
    # Causal, over the last SMOOTHING_WINDOW: the median at i depends on costs up to i only.
    values = [float(i % 7) for i in range(40)]
    long = curve_of(values)
    for index in (5, 20, 39):
        window = values[max(0, index - SMOOTHING_WINDOW + 1) : index + 1]
        assert long.medians[index] == pytest.approx(float(np.median(window)))


def test_best_cost_is_kept_per_backend():
    curve = RunCurve(1, "#1", "pendulum", Path("."))
    for iteration, (cost, backend) in enumerate([(9.0, "reality"), (4.0, "reality"), (6.0, "hardware")]):
        curve.append(record(iteration, cost, backend=backend))
    curve.append(record(3, math.nan, backend="hardware"))
    assert curve.best_by_backend() == {"reality": 4.0, "hardware": 6.0}


def test_a_figure_after_2000_iterations_is_no_larger_than_after_100():
    rng = np.random.default_rng(0)
    costs = list(3 + 15 * rng.random(2000) ** 8)
    costs[1500] = 400.0  # a spike late in the run
    sizes = {}
    for length in (100, 150, 400, 1000, 2000):
        curve = curve_of(costs[:length])
        figure = cost_figure([Shown(curve, "#1f77b4")], "pendulum", compiling=False)
        raw, median = figure["data"]
        assert len(raw["x"]) <= POINTS and len(median["x"]) <= POINTS
        sizes[length] = len(FigureJSON(figure).json)
    # Longer runs have longer numbers of episodes ("5997" against "297"), no more of them.
    assert max(sizes.values()) <= 1.15 * sizes[100], sizes
    # Min–max decimation keeps the spike that a stride would skip.
    _, ys = min_max_decimated(list(range(2000)), costs, 32)
    assert max(ys) == 400.0 and min(ys) == pytest.approx(min(costs), rel=1e-3)


def test_a_log_cost_axis_labels_its_ticks_in_full():
    """Plotly labels the values between decades by their first digit: 20 read "2" at the top of a pendulum
    plot. The axis names its ticks itself, only those a view of the costs shown can reach."""
    axis = cost_figure([Shown(curve_of([18.0, 9.0, 4.0, 2.6]), "#1f77b4")], "pendulum", compiling=False)[
        "layout"
    ]["yaxis"]
    assert axis["type"] == "log"
    assert axis["ticktext"] == ["2", "3", "4", "6", "8", "10", "15", "20"]
    assert axis["tickvals"] == pytest.approx([2, 3, 4, 6, 8, 10, 15, 20])
    robot = cost_figure([Shown(curve_of([-0.2, -0.3]), "#1f77b4")], "robotB", compiling=False)
    assert robot["layout"]["yaxis"]["type"] == "linear" and "tickvals" not in robot["layout"]["yaxis"]


def test_a_run_of_one_iteration_is_drawn_as_a_dot():
    """After the first Step there is one cost: a line of one point would draw nothing."""
    (_, median) = curve_traces(Shown(curve_of([-0.2063]), "#1f77b4"), 17)
    assert median["mode"] == "markers" and median["y"] == [-0.2063]
    (_, longer) = curve_traces(Shown(curve_of([-0.2063, -0.21]), "#1f77b4"), 34)
    assert longer["mode"] == "lines"


def test_markers_follow_the_clear_and_compiling_is_said():
    curve = curve_of([5.0] * 30)
    curve.mark("α 0.544 → 1", backend=False)
    curve.append(record(30, 4.0, backend="hardware"))
    curve.mark("backend Reality model → Hardware rig", backend=True)
    figure = cost_figure([Shown(curve, "#1f77b4")], "pendulum", compiling=False)
    texts = [annotation["text"] for annotation in figure["layout"]["annotations"]]
    assert texts == ["α 0.544 → 1, it 29", "backend Reality model → Hardware rig, it 30"]
    assert [shape["x0"] for shape in figure["layout"]["shapes"]] == [87, 90]  # where each iteration began
    cleared = cost_figure([Shown(curve, "#1f77b4", start=30)], "pendulum", compiling=False)
    assert [a["text"] for a in cleared["layout"]["annotations"]] == [texts[1]]
    empty = RunCurve(2, "#2", "pendulum", Path("."))
    waiting = cost_figure([Shown(empty, "#1f77b4")], "pendulum", compiling=True)
    assert "compiling…" in waiting["layout"]["title"]["text"]
    assert any("compiling" in a["text"] for a in waiting["layout"]["annotations"])


def test_the_race_plot_has_the_legs_in_their_colours_and_a_finish_line():
    plan = race_plan(DASHBOARD_DEFAULTS)
    curves = tuple(
        curve_of([10.0 - step * (index + 1) * 0.01 for step in range(50)], number=index + 1)
        for index, _ in enumerate(plan.legs)
    )
    race = RaceView(plan, curves, False, "")
    figure = race_figure(race)
    legends = [trace for trace in figure["data"] if trace.get("showlegend", True)]
    assert [trace["name"] for trace in legends] == [leg.label for leg in plan.legs]
    assert [trace["line"]["color"] for trace in legends] == [
        hex_color(RACE_COLORS[leg.algo]) for leg in plan.legs
    ]
    finish = figure["layout"]["shapes"][0]
    assert finish["x0"] == plan.budget and figure["layout"]["xaxis"]["range"][1] > plan.budget
    standings = standings_markdown(race).splitlines()
    assert "CMA-ES" in standings[1]  # it descended fastest here, so it leads
    assert all(f"150/{plan.budget} episodes" in line for line in standings[1:])


def test_the_race_card_counts_a_threshold_reached_when_it_holds_as_the_reproduction_does():
    """One lucky evaluation is no arrival: the card uses the reproduction's rule, the first of five
    measurements in a row at or below the threshold; its final costs are where the bold curves end."""
    plan = race_plan(DASHBOARD_DEFAULTS)
    lucky = [9.0] * 10 + [5.0] + [9.0] * 10  # once below 6, never again
    holds = [9.0] * 10 + [5.5, 5.0, 5.8, 4.9, 5.2] + [9.0]  # five in a row from iteration 10
    broken = [9.0] * 10 + [5.5, 5.0, math.nan, 4.9, 5.2, 5.0, 5.1, 5.3, 9.0]  # a failed one breaks a run
    curves = tuple(curve_of(costs, number=index + 1) for index, costs in enumerate((lucky, holds, broken)))
    assert [episodes_to(curve, 6) for curve in curves] == [None, 33, 42]  # 3 episodes an iteration
    card = result_card(plan, curves).splitlines()
    first, second, third = (leg.label for leg in plan.legs)
    expected = f"- cost ≤ 6: {second} 33 episodes, {third} 42 episodes, {first} not within {plan.budget}"
    assert expected in card
    window = SMOOTHING_WINDOW
    finals = [final_median(curve) for curve in curves]
    assert finals == [9.0, np.median(holds[-window:]), pytest.approx(np.nanmedian(broken[-window:]))]
    assert any(line.startswith(f"- final cost (median of the last {window}): {first} 9, ") for line in card)


def test_the_plane_figure_stretches_along_the_surrogate_at_small_alpha():
    rng = np.random.default_rng(3)
    n = 400
    history = rng.normal(size=(1, n))
    spans = {}
    for alpha in (0.1, 0.9):
        sampling = guided_sampling(0.5, alpha, history, rank=1)
        perturbations = rng.normal(size=(2, n)) * 0.01
        plane = search_plane(
            perturbations, rng.normal(size=n), rng.normal(size=n) * 0.01, sampling, history[0]
        )
        figure = plane_figure(plane, "plane")
        ellipse = figure["data"][0]
        spans[alpha] = (max(ellipse["x"]) - min(ellipse["x"])) / (max(ellipse["y"]) - min(ellipse["y"]))
        assert len(figure["data"][1]["x"]) + len(figure["data"][2]["x"]) == 4  # the 2P samples
        assert {a["text"] for a in figure["layout"]["annotations"]} >= {"surrogate", "estimate", "step"}
        json.dumps(figure, allow_nan=False)
    assert spans[0.1] > 5 * spans[0.9] > 5


@pytest.fixture
def session(tmp_path):
    made = TrainingSession(FAST, tmp_path / "runs", autostart=False)
    made.start_thread()
    made.wait_until(lambda snapshot: len(snapshot.runs) == 1, WAIT_S)
    yield made
    made.stop()
    assert not [t for t in threading.enumerate() if t.name == "training-session"]


def test_the_cosine_plot_lines_up_with_the_costs_and_shows_its_mean_its_changes_gaps_and_chance():
    """Episodes on x (as the cost plot, above it), the running mean bold and restarting at each change, the
    changes marked, no line across the α = 1 iterations (no surrogate, so no cosine), and the band a random
    direction of n dimensions stays in (±2/√n)."""
    rng = np.random.default_rng(1)
    curve = RunCurve(1, "#1", "pendulum", Path("."), parameters=4801)
    cosines = [*(0.3 + 0.4 * rng.standard_normal(30)), *[None] * 20, *(0.2 + 0.4 * rng.standard_normal(25))]
    for iteration, cosine in enumerate(cosines):
        curve.append(
            {**record(iteration, 3.0), "surrogate_cosine": None if cosine is None else float(cosine)}
        )
        if iteration in (30, 50):
            curve.mark("α 0.115 → 1" if iteration == 30 else "α 1 → 0.02", backend=False)
    assert curve.cosine_means[29] == pytest.approx(np.mean(cosines[15:30]))
    assert all(math.isnan(mean) for mean in curve.cosine_means[30:50])
    assert curve.cosine_means[50] == pytest.approx(cosines[50])  # restarted at the change
    assert curve.cosine_means[-1] == pytest.approx(np.mean(cosines[60:75]))
    figure = cosine_figure([Shown(curve, "#1f77b4")], "pendulum")
    raw, mean = figure["data"]
    assert figure["layout"]["xaxis"]["title"]["text"] == "episodes"
    assert figure["layout"]["xaxis"]["range"] == [0, curve.episodes[-1]]
    gap = (curve.episodes[29], curve.episodes[50])  # the last cosine before α = 1 and the first after
    for trace in (raw, mean):
        assert trace["x"].count(None) == 1 and trace["y"].count(None) == 1
        cut = trace["x"].index(None)
        assert max(trace["x"][:cut]) <= gap[0] and min(trace["x"][cut + 1 :]) >= gap[1]
    assert mean["y"][mean["x"].index(curve.episodes[-1])] == pytest.approx(curve.cosine_means[-1], abs=1e-3)
    texts = [annotation["text"] for annotation in figure["layout"]["annotations"]]
    assert texts[:2] == ["α 0.115 → 1, it 30", "α 1 → 0.02, it 50"]
    band = figure["layout"]["shapes"][0]
    assert (band["y0"], band["y1"]) == pytest.approx((-2 / math.sqrt(4801), 2 / math.sqrt(4801)))
    assert "n = 4,801" in texts[2] and NO_COSINE not in texts
    ended_at_alpha_1 = cosine_figure(
        [Shown(curve_of([3.0] * 3), "#1f77b4"), Shown(_ending_without(), "#d62728")], "x"
    )
    assert NO_COSINE in [annotation["text"] for annotation in ended_at_alpha_1["layout"]["annotations"]]
    json.loads(FigureJSON(figure).json)  # nulls, no NaN: valid JSON


def _ending_without() -> RunCurve:
    curve = curve_of([3.0] * 5, number=2)
    curve.append({**record(5, 3.0), "surrogate_cosine": None})
    return curve


def test_a_cosine_figure_after_2000_iterations_is_no_larger_than_after_100():
    rng = np.random.default_rng(2)
    cosines = np.clip(0.3 + 0.4 * rng.standard_normal(2000), -1, 1)
    sizes = {}
    for length in (100, 400, 2000):
        curve = RunCurve(1, "#1", "pendulum", Path("."), parameters=4801)
        for iteration in range(length):
            curve.append({**record(iteration, 3.0), "surrogate_cosine": float(cosines[iteration])})
        figure = cosine_figure([Shown(curve, "#1f77b4")], "pendulum")
        assert all(len(trace["x"]) <= POINTS for trace in figure["data"])
        sizes[length] = len(FigureJSON(figure).json)
    assert max(sizes.values()) <= 1.15 * sizes[100], sizes


def step(session: TrainingSession, times: int = 1) -> None:
    for _ in range(times):
        done = len(session.snapshot().runs[-1].costs)
        session.step()
        session.wait_until(lambda snapshot, done=done: len(snapshot.runs[-1].costs) == done + 1, WAIT_S)


def test_a_live_change_marks_the_curve_and_the_legend_and_header_say_what_is_in_effect(session):
    step(session, 2)
    before = session.snapshot().runs[-1].label
    assert f"α={FAST.alpha:g}" in before
    session.update(alpha=1.0)
    step(session, 1)
    snapshot = session.snapshot()
    curve = snapshot.runs[-1]
    (marker,) = curve.markers
    rows = RunDirectory(curve.path).read_log()
    first_changed = next(row for row in rows if row["alpha"] == 1.0)
    assert (marker.iteration, marker.text, marker.backend) == (
        first_changed["iteration"],
        f"α {FAST.alpha:g} → 1",
        False,
    )
    assert marker.episodes == rows[first_changed["iteration"] - 1]["episodes"]
    assert "α=1 " in curve.label and "α=1 " in snapshot.status.message
    assert curve.plane is not None and len(curve.plane["samples"]) == 2 * FAST.pairs
    # Drawn with the marker, the median restarted there.
    figure = cost_figure([Shown(curve, "#1f77b4")], "pendulum", compiling=False)
    labels = [a["text"] for a in figure["layout"]["annotations"]]
    assert f"α {FAST.alpha:g} → 1, it {marker.iteration}" in labels
    assert curve.medians[-1] == curve.costs[-1]
    assert curve.parameters == make_task(FAST).theta0.size  # the cosine plot's chance level


def test_a_change_of_backend_is_marked_and_best_costs_are_kept_per_backend(session):
    step(session, 1)
    session.update(backend="reality")
    step(session, 1)
    curve = session.snapshot().runs[-1]
    (marker,) = curve.markers
    assert marker.backend and marker.text.startswith("backend Simulated (DRS) → Reality model")
    assert set(curve.best_by_backend()) == {"drs", "reality"}
    table = stats_markdown(session.snapshot().status, curve)
    assert "best cost · DRS" in table and "best cost · reality" in table
    figure = cost_figure([Shown(curve, "#1f77b4")], "pendulum", compiling=False)
    assert figure["layout"]["shapes"][0]["line"]["color"] == BACKEND_MARKER_COLOR
