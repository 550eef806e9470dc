"""The paper's figures from a summary: the centroid's cost (or the pendulum's rig cost) against episodes,
mean ± standard error on the left, median with the interquartile range on the right, one colour per
method, the threshold dashed, sim-only references dash-dotted.

HTML is always written (plotly.js sits beside it, so the page opens offline); PNG needs kaleido and a
Chromium on the PATH (Debian's ``chromium``), and when either is missing the reason is returned instead.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import plotly.graph_objects as go
from plotly.subplots import make_subplots

LOG_FLOOR = 1e-3
"""Where the rig cost's log axis clips a mean − standard error band that reaches 0 or below."""

COLOURS = {
    "guided": "#d62728",
    "guided_alpha1": "#8c564b",
    "guided_adaptive": "#ff7f0e",
    "guided_pretrained": "#e377c2",
    "vanilla": "#1f77b4",
    "cma": "#2ca02c",
    "gd": "#7f7f7f",
    "gd_sim": "#7f7f7f",
    "gd_naive": "#7f7f7f",
    "gd_toi": "#9467bd",
}


def learning_curves(summary: Mapping, cost_label: str, metric: str = "cost") -> go.Figure:
    """The curves of ``metric``: ``cost`` (with the floor estimate) or ``rig_cost`` (the pendulum's rig
    cost, against its own threshold). Sim-only references are horizontal lines at their median deployed
    value: they spend no episodes."""
    rig = metric == "rig_cost"
    figure = make_subplots(
        rows=1,
        cols=2,
        shared_yaxes=True,
        subplot_titles=("mean ± standard error over seeds", "median and interquartile range"),
        horizontal_spacing=0.05,
    )
    episodes = summary["grid_episodes"]
    for method, entry in summary["methods"].items():
        scores = entry["rig"] if rig else entry
        _method_traces(figure, episodes, method, scores, len(entry["seeds"]), LOG_FLOOR if rig else None)
    threshold = summary["rig_threshold"] if rig else summary["threshold"]
    for col in (1, 2):
        _line(figure, threshold, f"threshold {threshold:g}", "dash", "black", col, "top left")
        if not rig and summary.get("floor") is not None:
            text = f"lowest found ≈ {summary['floor']:g}"
            _line(figure, summary["floor"], text, "dot", "black", col, "bottom left")
        for method, reference in (summary.get("references") or {}).items():
            median = reference["rig_cost_spread" if rig else "cost_spread"]["median"]
            if median is not None:
                label = f"{method}: sim only, 0 episodes ({median:.3g})"
                _line(figure, median, label, "dashdot", COLOURS.get(method, "#17becf"), col, "bottom right")
        figure.update_xaxes(
            title_text="episodes on the evaluation backend (2P + 1 per iteration)", row=1, col=col
        )
    figure.update_yaxes(title_text=cost_label, row=1, col=1)
    if rig:
        figure.update_yaxes(type="log")
    figure.update_layout(
        title=summary["title"] + (" — rig cost" if rig else ""),
        template="plotly_white",
        width=1200,
        height=520,
        legend={"orientation": "h", "y": -0.2},
    )
    return figure


def _method_traces(
    figure: go.Figure, episodes: list, method: str, scores: Mapping, seeds: int, floor: float | None
) -> None:
    """A method's mean and median curves with their bands; ``floor`` clips the lower bands (log axes)."""
    colour = COLOURS.get(method, "#17becf")
    curve = scores["curve"]
    lower = _combine(curve["mean"], curve["stderr"], -1)
    if floor is not None:
        lower = [None if value is None else max(value, floor) for value in lower]
    upper = _combine(curve["mean"], curve["stderr"], +1)
    _band(figure, episodes, lower, upper, colour, col=1, group=method)
    _band(figure, episodes, curve["q25"], curve["q75"], colour, col=2, group=method)
    label = f"{method} ({seeds} seeds)"
    for col, values in ((1, curve["mean"]), (2, curve["median"])):
        figure.add_trace(
            go.Scatter(
                x=episodes,
                y=values,
                name=label,
                legendgroup=method,
                showlegend=col == 1,
                line={"color": colour},
            ),
            row=1,
            col=col,
        )


def _line(figure: go.Figure, y: float, text: str, dash: str, colour: str, col: int, position: str) -> None:
    figure.add_hline(
        y=y,
        line={"dash": dash, "color": colour, "width": 1},
        annotation_text=text,
        annotation_position=position,
        row=1,
        col=col,
    )


def write_figures(figures: Mapping[Path, go.Figure]) -> list[str]:
    """Write each ``stem``.html and ``stem``.png (one kaleido session for all the PNGs: each session
    starts a browser, seconds apiece); returns the problems (empty when every file was written)."""
    import plotly.io

    for stem, figure in figures.items():
        stem.parent.mkdir(parents=True, exist_ok=True)
        figure.write_html(stem.with_suffix(".html"), include_plotlyjs="directory")
    images = [stem.with_suffix(".png") for stem in figures]
    try:
        plotly.io.write_images(list(figures.values()), images, scale=1)
    except Exception as error:  # kaleido or its browser missing: the HTML still holds the figures
        return [
            f"{', '.join(map(str, images))} not written ({type(error).__name__}: {error}); "
            "install kaleido and Debian's chromium for PNG figures"
        ]
    return []


def _combine(mean: list, stderr: list, sign: int) -> list:
    return [None if m is None or s is None else m + sign * s for m, s in zip(mean, stderr, strict=True)]


def _band(figure: go.Figure, episodes: list, lower: list, upper: list, colour: str, *, col: int, group: str):
    """A filled band between ``lower`` and ``upper``, over the episodes where both are defined: a gap (None)
    inside the closed polygon would make plotly fill it as several pieces joined across the plot."""
    kept = [
        (x, low, high)
        for x, low, high in zip(episodes, lower, upper, strict=True)
        if low is not None and high is not None
    ]
    xs, lows, highs = ([row[i] for row in kept] for i in range(3))
    figure.add_trace(
        go.Scatter(
            x=xs + xs[::-1],
            y=highs + lows[::-1],
            fill="toself",
            fillcolor=_translucent(colour),
            line={"width": 0},
            hoverinfo="skip",
            showlegend=False,
            legendgroup=group,
        ),
        row=1,
        col=col,
    )


def _translucent(colour: str, opacity: float = 0.18) -> str:
    red, green, blue = (int(colour[index : index + 2], 16) for index in (1, 3, 5))
    return f"rgba({red},{green},{blue},{opacity})"
