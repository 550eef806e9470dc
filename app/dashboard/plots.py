"""The learning panel, shared by every client: the centroid's cost against episodes for every run of the
session (log scale where costs are positive), the surrogate–ES cosine against iteration, a stats table and
the events box.

Figures are rebuilt at most every ``PLOT_INTERVAL_S`` seconds and only when a curve grew, by the
dashboard's refresher thread: neither the training thread nor the scene's thread ever serialises a figure.
Runs of other environments stay in the legend, hidden until clicked, since their costs are not comparable.
"""

from __future__ import annotations

import math
import time

import plotly.graph_objects as go
import viser

from app.dashboard.runs import RunCurve
from app.dashboard.state import Event, Snapshot, Status

PLOT_INTERVAL_S = 1.0
MAX_POINTS = 1500  # per trace: more only slows the browser's redraw
EVENTS_SHOWN = 10
PANEL_WIDTH = 460
MARKDOWN_SPECIALS = "\\`*_{}[]()#+-.!|<>"


def escape_markdown(text: str) -> str:
    return "".join(f"\\{char}" if char in MARKDOWN_SPECIALS else char for char in text)


def _thinned(xs: list, ys: list) -> tuple[list, list]:
    """Every k-th point (and the last), so a long run costs the browser no more than ``MAX_POINTS``."""
    stride = max(1, math.ceil(len(xs) / MAX_POINTS))
    if stride == 1:
        return xs, ys
    keep = list(range(0, len(xs), stride))
    if keep[-1] != len(xs) - 1:
        keep.append(len(xs) - 1)
    return [xs[i] for i in keep], [ys[i] for i in keep]


def _layout(figure: go.Figure, title: str, x_title: str, y_title: str, revision: str) -> go.Figure:
    figure.update_layout(
        title={"text": title, "font": {"size": 13}},
        xaxis_title=x_title,
        yaxis_title=y_title,
        template="plotly_white",
        margin={"l": 55, "r": 10, "t": 36, "b": 40},
        legend={"orientation": "h", "y": -0.22, "font": {"size": 10}},
        uirevision=revision,  # keeps the user's zoom and legend clicks across updates
    )
    return figure


def cost_figure(curves: tuple[RunCurve, ...], env_label: str) -> go.Figure:
    figure = go.Figure()
    shown = []
    for curve in curves:
        if not curve.costs:
            continue
        visible = curve.env_label == env_label
        episodes, costs = _thinned(curve.episodes, curve.costs)
        trace = go.Scatter(
            x=episodes, y=costs, mode="lines", name=curve.label, visible=True if visible else "legendonly"
        )
        figure.add_trace(trace)
        if visible:
            shown += [cost for cost in costs if math.isfinite(cost)]
    logarithmic = bool(shown) and min(shown) > 0
    figure.update_yaxes(type="log" if logarithmic else "linear")
    y_title = "cost (log scale)" if logarithmic else "cost" + (" (linear: some costs ≤ 0)" if shown else "")
    return _layout(figure, f"centroid cost · {env_label}", "episodes", y_title, "cost")


def cosine_figure(curves: tuple[RunCurve, ...], env_label: str) -> go.Figure:
    figure = go.Figure()
    for curve in curves:
        if curve.env_label != env_label or not any(c is not None for c in curve.cosines):
            continue
        iterations, cosines = _thinned(curve.iterations, curve.cosines)
        figure.add_trace(go.Scatter(x=iterations, y=cosines, mode="lines", name=curve.label))
    figure.update_yaxes(range=[-1, 1])
    return _layout(figure, "surrogate–ES gradient cosine", "iteration", "cosine", "cosine")


def stats_markdown(status: Status) -> str:
    best = f"{status.best_cost:.5g}" if math.isfinite(status.best_cost) else "–"
    rows = [
        ("run", f"#{status.run}"),
        ("iteration", status.iterations),
        ("episodes", status.episodes),
        ("simulator rollouts", status.sim_rollouts),
        ("best cost", best),
        ("iterations/s", f"{status.iterations_per_second:.2f}"),
        ("dropped surrogates", status.dropped_surrogates),
        ("config version", status.config_version),
    ]
    return "| | |\n|---|---|\n" + "\n".join(f"| {name} | {value} |" for name, value in rows)


def events_markdown(events: tuple[Event, ...]) -> str:
    if not events:
        return "*No events yet.*"
    lines = []
    for event in reversed(events[-EVENTS_SHOWN:]):
        where = f"#{event.run}" + (f" · it {event.iteration}" if event.iteration is not None else "")
        lines.append(f"- **{where}** {escape_markdown(event.text)}")
    return "**Events** (newest first)\n\n" + "\n".join(lines)


class LearningPanel:
    """A panel docked left: stats, the two plots and the events box."""

    def __init__(self, server: viser.ViserServer):
        gui = server.gui
        self.panel = gui.add_panel()
        with self.panel.add_tab("Learning"):
            self.stats = gui.add_markdown("")
            self.cost = gui.add_plotly(go.Figure(), aspect=1.0)
            self.cosine = gui.add_plotly(go.Figure(), aspect=1.6)
            self.events = gui.add_markdown("")
        self.panel.dock_left()
        self.panel.set_width(PANEL_WIDTH)
        self._plotted: tuple | None = None
        self._plotted_at = -math.inf

    def refresh(self, snapshot: Snapshot, env_label: str) -> None:
        """Cheap texts every call; figures when a curve grew and ``PLOT_INTERVAL_S`` has passed."""
        self.stats.content = stats_markdown(snapshot.status)
        self.events.content = events_markdown(snapshot.events)
        shape = (env_label, tuple((curve.number, len(curve.costs)) for curve in snapshot.runs))
        if shape == self._plotted or time.monotonic() - self._plotted_at < PLOT_INTERVAL_S:
            return
        self.cost.figure = cost_figure(snapshot.runs, env_label)
        self.cosine.figure = cosine_figure(snapshot.runs, env_label)
        self._plotted, self._plotted_at = shape, time.monotonic()
