"""How a race is shown: a plot of its own (the three legs in their colours, the pre-registered cost
thresholds, a finish line at the episode budget), a standings line while it runs, and the result card
(``race.result_card``) once every leg has spent the budget."""

from __future__ import annotations

import math

from app.dashboard.curves import (
    COMPILING,
    Shown,
    curve_traces,
    layout,
    waiting_note,
    y_axis,
)
from app.dashboard.race import RaceView, episodes_to, final_median

FINISH_COLOR = "#222222"
THRESHOLD_COLOR = "#999999"


def hex_color(rgb: tuple[int, int, int]) -> str:
    return "#" + "".join(f"{channel:02x}" for channel in rgb)


def race_figure(race: RaceView) -> dict:
    """The legs' costs against episodes on an x-axis that already reaches the finish line."""
    plan = race.plan
    shown = [Shown(curve, hex_color(leg.color)) for leg, curve in zip(plan.legs, race.curves, strict=True)]
    traces = [trace for entry in shown for trace in curve_traces(entry, plan.budget)]
    for trace, leg in zip(traces[1::2], plan.legs, strict=True):
        trace["name"] = leg.label  # the legend names the method, the colour matches the 3D scene's label
    finish = {
        "type": "line",
        "x0": plan.budget,
        "x1": plan.budget,
        "y0": 0,
        "y1": 1,
        "xref": "x",
        "yref": "paper",
        "line": {"color": FINISH_COLOR, "width": 2.5},
    }
    shapes = [finish]
    annotations = [
        {
            "x": plan.budget,
            "y": 1,
            "xref": "x",
            "yref": "paper",
            "text": f"finish: {plan.budget} episodes",
            "showarrow": False,
            "xanchor": "right",
            "yanchor": "bottom",
            "font": {"size": 10},
        }
    ]
    for threshold in plan.thresholds:
        shapes.append(
            {
                "type": "line",
                "x0": 0,
                "x1": 1,
                "xref": "paper",
                "y0": threshold,
                "y1": threshold,
                "yref": "y",
                "line": {"color": THRESHOLD_COLOR, "width": 1, "dash": "dash"},
            }
        )
        annotations.append(
            {
                "x": 0,
                "y": threshold,
                "xref": "paper",
                "yref": "y",
                "text": f"cost {threshold:g}",
                "showarrow": False,
                "xanchor": "left",
                "yanchor": "bottom",
                "font": {"size": 9, "color": THRESHOLD_COLOR},
            }
        )
    if not any(curve.costs for curve in race.curves):
        annotations.append(waiting_note(COMPILING))
    figure_layout = layout(
        f"race · {plan.env_label} · {plan.budget} episodes each",
        "episodes",
        f"race {plan.env_label} {id(plan)}",
        shapes=shapes,
        annotations=annotations,
    )
    figure_layout["xaxis"]["range"] = [0, plan.budget * 1.04]
    figure_layout["yaxis"] = y_axis(shown)
    if figure_layout["yaxis"]["type"] == "log":
        costs = [c for curve in race.curves for c in curve.costs if math.isfinite(c)]
        low = min([*costs, *plan.thresholds])
        high = max([*costs, *plan.thresholds])
        figure_layout["yaxis"]["range"] = [math.log10(low) - 0.05, math.log10(high) + 0.05]
    return {"data": traces, "layout": figure_layout}


def standings_markdown(race: RaceView) -> str:
    """While the race runs: each leg's episodes, its median cost now and when it reached each
    threshold, best first."""
    plan = race.plan
    rows = []
    for leg, curve in zip(plan.legs, race.curves, strict=True):
        median = final_median(curve)
        spent = curve.episodes[-1] if curve.episodes else 0
        reached = [
            f"≤ {threshold:g} at {episodes}"
            for threshold in plan.thresholds
            if (episodes := episodes_to(curve, threshold)) is not None
        ]
        rows.append((median, leg.label, spent, reached))
    rows.sort(key=lambda row: (not math.isfinite(row[0]), row[0]))
    lines = [f"**Race under way** · {plan.env_label} · standings, lowest median cost first"]
    for median, label, spent, reached in rows:
        cost = f"median cost {median:.4g}" if math.isfinite(median) else "compiling…"
        extra = f" · {', '.join(reached)}" if reached else ""
        lines.append(f"- **{label}**: {spent}/{plan.budget} episodes · {cost}{extra}")
    return "\n".join(lines)
