"""The learning curves as Plotly figures of bounded size: what the dashboard sends every viewer.

Every figure is rebuilt from the runs' full curves, but each trace of a run holds at most ``POINTS``
points, so a figure after 2,000 iterations is no larger than after 100 and a classroom's traffic stays
flat over a run. Points are grouped into buckets along x whose width has two significant digits, so it
changes only when the run has grown by a tenth or more and what is drawn stays put between updates
instead of flickering as buckets shift (and a figure has 91 to 100 buckets once it is full):

- the raw centroid cost is drawn faint, as the lowest and the highest cost of each of ``POINTS / 2``
  buckets in the order they occurred (min–max decimation: every spike stays visible at any length, and
  with fewer points than that every point is drawn as it is);
- the running median (``RunCurve.medians``) bold, its last value in each of ``POINTS`` buckets;
- a dotted vertical marker at every live change, labelled "α 0.544 → 1, it 724"; orange where the
  evaluation backend changed.

The surrogate–ES cosine is drawn the same way under it, against episodes too (so the two line up),
with its running mean bold and the band a random direction would stay in (``cosine_figure``).

Figures are plain dicts, serialised once to JSON by ``FigureJSON``: Plotly's own figure objects validate
every property, which costs more than building these.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.dashboard.runs import RunCurve

POINTS = 100  # per trace: about 4 px each in the learning panel, reached after 100 iterations
MARKERS_SHOWN = 12  # per figure, the newest: a slider dragged for a minute must not fill the plot
MARKER_TEXT = 44  # characters of a marker's label
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
SETTINGS_MARKER_COLOR = "#666666"
BACKEND_MARKER_COLOR = "#e07b00"
COMPILING = "compiling… the first iteration builds the simulator"
NO_COSINE = "no cosine now: at α = 1, plain ES asks the simulator for nothing"


class FigureJSON:
    """A figure already in Plotly's JSON, for ``GuiPlotlyHandle.figure`` (which asks for ``to_json()``)."""

    def __init__(self, figure: dict):
        self.json = json.dumps(figure, separators=(",", ":"), allow_nan=False)

    def to_json(self) -> str:
        return self.json


@dataclass(frozen=True)
class Shown:
    """A curve as a figure shows it: from index ``start`` on (``Clear plots`` moves it), in ``color``."""

    curve: RunCurve
    color: str
    start: int = 0


def run_color(number: int) -> str:
    return PALETTE[(number - 1) % len(PALETTE)]


def bucket_width(extent: float, buckets: int = POINTS) -> float:
    """The smallest width of two significant digits (at least 1: x counts episodes or iterations) that
    covers ``extent`` with at most ``buckets`` buckets (strictly wider than extent / buckets: x starts
    at 0)."""
    needed = extent / buckets
    if needed <= 1:
        return 1.0
    unit = 10.0 ** (math.floor(math.log10(needed)) - 1)  # two significant digits
    return (math.floor(needed / unit) + 1) * unit


def _groups(xs: np.ndarray, width: float) -> list[slice]:
    """Slices of consecutive points (xs ascending) falling into the same bucket."""
    bucket = np.floor(xs / width)
    edges = np.flatnonzero(np.diff(bucket)) + 1
    bounds = [0, *edges.tolist(), len(xs)]
    return [slice(start, stop) for start, stop in itertools.pairwise(bounds) if stop > start]


def min_max_decimated(xs: Sequence[float], ys: Sequence[float], width: float) -> tuple[list, list]:
    """Per bucket, its lowest and highest finite y at their own x, in the order they occurred."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    finite = np.isfinite(ys)
    xs, ys = xs[finite], ys[finite]
    out_x, out_y = [], []
    for group in _groups(xs, width):
        low, high = group.start + int(np.argmin(ys[group])), group.start + int(np.argmax(ys[group]))
        for index in sorted({low, high}):
            out_x.append(float(xs[index]))
            out_y.append(_short(ys[index]))
    return out_x, out_y


def last_per_bucket(xs: Sequence[float], ys: Sequence[float], width: float) -> tuple[list, list]:
    """Per bucket, its last finite point."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    finite = np.isfinite(ys)
    xs, ys = xs[finite], ys[finite]
    last = [group.stop - 1 for group in _groups(xs, width)]
    return [float(xs[i]) for i in last], [_short(ys[i]) for i in last]


def with_gaps(decimate, xs: Sequence[float], ys: Sequence[float], width: float) -> tuple[list, list]:
    """``decimate`` (``min_max_decimated`` or ``last_per_bucket``) applied to each run of consecutive
    finite ys, the runs joined by a null, where Plotly breaks the line: iterations without a value (at
    α = 1 Guided-ES has no surrogate) show as a gap instead of a straight line across them."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    finite = np.isfinite(ys)
    bounds = [0, *(np.flatnonzero(np.diff(finite.astype(int))) + 1).tolist(), len(ys)]
    out_x: list = []
    out_y: list = []
    for start, stop in itertools.pairwise(bounds):
        if stop > start and finite[start]:
            run_x, run_y = decimate(xs[start:stop], ys[start:stop], width)
            if out_x:
                out_x.append(None)
                out_y.append(None)
            out_x += run_x
            out_y += run_y
    return out_x, out_y


def _short(value: float) -> float:
    """4 significant digits: what a 400-pixel plot can show, and a third of the JSON."""
    return float(f"{value:.4g}")


def curve_traces(shown: Shown, extent: float) -> list[dict]:
    """The faint raw cost and the bold median of one run, as Plotly traces, for an x-axis of ``extent``
    episodes."""
    curve, start = shown.curve, shown.start
    xs = curve.episodes[start:]
    raw_x, raw_y = min_max_decimated(xs, curve.costs[start:], bucket_width(extent, POINTS // 2))
    median_x, median_y = last_per_bucket(xs, curve.medians[start:], bucket_width(extent))
    group = f"run{curve.number}"
    return [
        {
            "type": "scatter",
            "mode": "lines",
            "x": raw_x,
            "y": raw_y,
            "line": {"color": shown.color, "width": 1},
            "opacity": 0.3,
            "legendgroup": group,
            "showlegend": False,
            "hoverinfo": "skip",
        },
        {
            "type": "scatter",
            # A line needs two points: after the first Step the run's one cost is drawn as a dot.
            "mode": "lines" if len(median_x) > 1 else "markers",
            "x": median_x,
            "y": median_y,
            "name": curve.label,
            "line": {"color": shown.color, "width": 2.5},
            "legendgroup": group,
            "hovertemplate": "%{y:.4g} at %{x} episodes<extra>median</extra>",
        },
    ]


def marker_shapes(shown: Sequence[Shown]) -> tuple[list[dict], list[dict]]:
    """(shapes, annotations): a vertical line and a label per live change of the shown curves."""
    markers = []
    for entry in shown:
        first = entry.curve.iterations[entry.start] if entry.start < len(entry.curve.iterations) else None
        markers += [m for m in entry.curve.markers if first is not None and m.iteration >= first]
    markers.sort(key=lambda marker: marker.episodes)
    shapes, annotations = [], []
    for marker in markers[-MARKERS_SHOWN:]:
        color = BACKEND_MARKER_COLOR if marker.backend else SETTINGS_MARKER_COLOR
        text = marker.text if len(marker.text) <= MARKER_TEXT else marker.text[: MARKER_TEXT - 1] + "…"
        shapes.append(_vertical(marker.episodes, color, "dot"))
        annotations.append(
            {
                "x": marker.episodes,
                "y": 1,
                "xref": "x",
                "yref": "paper",
                "text": f"{text}, it {marker.iteration}",
                "textangle": -90,
                "showarrow": False,
                "xanchor": "right",
                "yanchor": "top",
                "font": {"size": 10, "color": color},
                "bgcolor": "rgba(255,255,255,0.75)",
            }
        )
    return shapes, annotations


def _vertical(x: float, color: str, dash: str, width: float = 1.2) -> dict:
    return {
        "type": "line",
        "x0": x,
        "x1": x,
        "y0": 0,
        "y1": 1,
        "xref": "x",
        "yref": "paper",
        "line": {"color": color, "width": width, "dash": dash},
    }


# Log-axis ticks written out in full: plotly's own label the values between decades by their first digit
# only, so a plot from 2.5 to 25 read "2" at its top (for 20).
LOG_TICKS = tuple(m * 10**e for e in range(-2, 4) for m in (1, 1.5, 2, 3, 4, 6, 8))


def y_axis(shown: Sequence[Shown]) -> dict:
    """Log scale when every cost shown is positive (the pendulum's), else linear (robots' are negative)."""
    costs = [c for entry in shown for c in entry.curve.costs[entry.start :] if math.isfinite(c)]
    if costs and min(costs) > 0:
        low, high = min(costs) / 1.5, max(costs) * 1.5  # the ticks a view of these costs can show
        ticks = [value for value in LOG_TICKS if low <= value <= high]
        return {
            "type": "log",
            "title": {"text": "cost (log scale)"},
            "tickvals": ticks,
            "ticktext": [f"{value:g}" for value in ticks],
        }
    return {"type": "linear", "title": {"text": "cost"}}


def layout(title: str, x_title: str, revision: str, **extra) -> dict:
    return {
        "title": {"text": title, "font": {"size": 13}, "x": 0.02, "xanchor": "left"},
        "xaxis": {"title": {"text": x_title}, "rangemode": "tozero"},
        "template": {"layout": {"plot_bgcolor": "white", "paper_bgcolor": "white"}},
        "margin": {"l": 55, "r": 10, "t": 34, "b": 40},
        "legend": {"orientation": "h", "y": -0.2, "font": {"size": 10}},
        "uirevision": revision,  # keeps the user's zoom and legend clicks across updates
        "hovermode": "closest",
        **extra,
    }


def waiting_note(text: str) -> dict:
    """A large grey note across the middle of an empty plot."""
    return {
        "text": text,
        "xref": "paper",
        "yref": "paper",
        "x": 0.5,
        "y": 0.5,
        "showarrow": False,
        "font": {"size": 13, "color": "#888888"},
    }


def cost_figure(shown: Sequence[Shown], env_label: str, *, compiling: bool) -> dict:
    """One environment's runs: centroid cost against episodes, with the live changes marked."""
    extent = max((entry.curve.episodes[-1] for entry in shown if entry.curve.episodes), default=0)
    traces = [trace for entry in shown for trace in curve_traces(entry, extent)]
    shapes, annotations = marker_shapes(shown)
    if compiling:
        annotations.append(waiting_note(COMPILING))
    title = f"centroid cost · {env_label}" + (" · compiling…" if compiling else "")
    figure_layout = layout(title, "episodes", f"cost {env_label}", shapes=shapes, annotations=annotations)
    figure_layout["yaxis"] = y_axis(shown)
    if not any(trace["x"] for trace in traces):  # no point yet: no made-up axis ranges either
        figure_layout["xaxis"]["showticklabels"] = figure_layout["yaxis"]["showticklabels"] = False
    return {"data": traces, "layout": figure_layout}


def cosine_figure(shown: Sequence[Shown], env_label: str) -> dict:
    """The surrogate–ES cosine against episodes, under the cost plot and read like it: faint raw values
    (min–max decimated), their bold running mean, the live changes marked, and the band a direction
    unrelated to the simulator's would stay in (±2/√n: a cosine with a random direction of n dimensions
    has standard deviation 1/√n), so that a class sees at once whether the real episodes confirm the
    simulator's direction (above the band), contradict it (below) or say nothing (inside)."""
    extent = max((entry.curve.episodes[-1] for entry in shown if entry.curve.episodes), default=0)
    traces = [trace for entry in shown for trace in _cosine_traces(entry, extent)]
    shapes, annotations = marker_shapes(shown)
    parameters = next((entry.curve.parameters for entry in shown if entry.curve.parameters), 0)
    if parameters:
        chance = 2 / math.sqrt(parameters)
        shapes.insert(0, _chance_band(chance))
        annotations.append(_chance_label(chance, parameters))
    if shown and _ends_without_cosine(shown[-1].curve):
        annotations.append(_corner_note(NO_COSINE))
    title = (
        f"surrogate–ES gradient cosine · {env_label}<br><sup>+1: the real episodes confirm the simulator's "
        "direction · −1: they contradict it</sup>"
    )
    figure_layout = layout(title, "episodes", f"cosine {env_label}", shapes=shapes, annotations=annotations)
    figure_layout["margin"] = {**figure_layout["margin"], "t": 48}
    figure_layout["showlegend"] = False  # the runs' colours are the cost plot's, named in its legend
    figure_layout["yaxis"] = {"range": [-1, 1], "title": {"text": "cosine"}, "zeroline": True}
    if extent > 0:  # the cost plot's episodes, also where the newest iterations have no cosine
        figure_layout["xaxis"]["range"] = [0, extent]
    return {"data": traces, "layout": figure_layout}


def _cosine_traces(entry: Shown, extent: float) -> list[dict]:
    """One run's faint raw cosines and bold running mean (none before its first cosine)."""
    curve, start = entry.curve, entry.start
    xs = curve.episodes[start:]
    cosines = [math.nan if c is None else c for c in curve.cosines[start:]]
    raw_x, raw_y = with_gaps(min_max_decimated, xs, cosines, bucket_width(extent, POINTS // 2))
    mean_x, mean_y = with_gaps(last_per_bucket, xs, curve.cosine_means[start:], bucket_width(extent))
    if not raw_x:
        return []
    raw = {"type": "scatter", "mode": "lines", "x": raw_x, "y": raw_y, "opacity": 0.3, "hoverinfo": "skip"}
    mean = {
        "type": "scatter",
        "mode": "lines" if len(mean_x) > 1 else "markers",
        "x": mean_x,
        "y": mean_y,
        "name": f"#{curve.number}",
        "hovertemplate": "%{y:.2f} at %{x} episodes<extra>mean</extra>",
    }
    return [
        {**raw, "line": {"color": entry.color, "width": 1}},
        {**mean, "line": {"color": entry.color, "width": 2.5}},
    ]


def _ends_without_cosine(curve: RunCurve) -> bool:
    """A run with cosines whose newest iteration has none: a live change to α = 1 (Guided-ES then builds
    no surrogate; the other strategies never have a cosine, and their plot is hidden)."""
    return bool(curve.cosines) and curve.cosines[-1] is None and any(c is not None for c in curve.cosines)


def _corner_note(text: str) -> dict:
    """A smaller grey note in the plot's bottom right corner, over the curve's newest end."""
    corner = {"x": 1, "y": 0.02, "xanchor": "right", "yanchor": "bottom", "bgcolor": "rgba(255,255,255,0.85)"}
    return {**waiting_note(text), **corner, "font": {"size": 11, "color": "#666666"}}


def _chance_band(half_width: float) -> dict:
    return {
        "type": "rect",
        "xref": "paper",
        "x0": 0,
        "x1": 1,
        "yref": "y",
        "y0": -half_width,
        "y1": half_width,
        "fillcolor": "rgba(120,120,120,0.25)",
        "line": {"width": 0},
        "layer": "below",
    }


def _chance_label(half_width: float, parameters: int) -> dict:
    return {
        "x": 1,
        "y": half_width,
        "xref": "paper",
        "yref": "y",
        "text": f"a random direction (n = {parameters:,}): within ±{half_width:.2g}",
        "showarrow": False,
        "xanchor": "right",
        "yanchor": "bottom",
        "font": {"size": 10, "color": "#666666"},
        "bgcolor": "rgba(255,255,255,0.75)",
    }
