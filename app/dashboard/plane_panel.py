"""The search-plane panel: what one Guided-ES iteration did, redrawn from the plane the trainer recorded
(``optimizers.plane``, the ``plane`` of each log row) after an iteration, at most every
``PLANE_INTERVAL_S`` (a Step shows its plane at once; while training runs, a plane redrawn five times a
second could not be read, and every viewer would receive each one).

In the plane of e1 (the surrogate's descent direction) and e2 (the estimate's part orthogonal to it), drawn
to scale on both axes: the 2P perturbations as points (filled θ+ε, open θ−ε), the 1-σ ellipse of the
distribution they were drawn from, the surrogate, the ES estimate and the step as arrows (one common scale
factor, printed, so that their directions and the step's length compare), and below a bar splitting the
expected ‖ε‖² between the full space (α) and the surrogate subspace (1 − α). A smaller α moves the
perturbations' energy into the subspace: the ellipse grows along the subspace's directions (e1, and e2
as far as it lies in the subspace) and thins across it.
"""

from __future__ import annotations

import math
import time

import numpy as np
import viser

from app.dashboard.choices import ALGORITHM_LABELS
from app.dashboard.curves import FigureJSON, layout, waiting_note
from app.dashboard.runs import RunCurve
from app.dashboard.state import Snapshot

ELLIPSE_POINTS = 64
PLANE_INTERVAL_S = 1.0
SURROGATE_COLOR, ESTIMATE_COLOR, STEP_COLOR = "#2ca02c", "#d62728", "#222222"
SAMPLE_COLOR, ELLIPSE_COLOR = "#1f77b4", "rgba(31,119,180,0.15)"
FULL_COLOR, SUBSPACE_COLOR = "#9ecae1", "#74c476"
EXPLANATION = (
    "Points: this iteration's 2P perturbations ±ε, projected (θ units). Ellipse: 1 σ of the distribution "
    "they were drawn from, along e1 and e2. A small α puts most of the search into the subspace of the "
    "last k surrogates: the ellipse is large along every direction of that subspace (so it is round when "
    "e2 lies in it too, as the estimate mostly does) and thin across it; at α = 1 (plain ES) it is a "
    "circle: every direction alike. The estimate is a weighted sum of the perturbations: the pairs "
    "that moved it lie out along e2. Arrows: the surrogate's and the estimate's descent directions and "
    "the step taken. Bar: how α splits E‖ε‖² between the full space and the subspace."
)


def ellipse(axes: list[float], correlation: float) -> tuple[list[float], list[float]]:
    """The 1-σ contour of a 2-D Gaussian with standard deviations ``axes`` and ``correlation``."""
    a, b = axes
    covariance = np.array([[a * a, correlation * a * b], [correlation * a * b, b * b]])
    values, vectors = np.linalg.eigh(covariance)
    angles = np.linspace(0.0, 2 * math.pi, ELLIPSE_POINTS + 1)
    circle = np.stack([np.cos(angles), np.sin(angles)])
    contour = vectors @ (np.sqrt(np.maximum(values, 0.0))[:, None] * circle)
    return _short(contour[0]), _short(contour[1])


def _short(values) -> list[float]:
    return [float(f"{value:.4g}") for value in np.asarray(values, float)]


def _arrow(point: list[float], scale: float, color: str, text: str, side: str) -> list[dict]:
    """An arrow from the origin to ``point``·``scale`` and its name at the head (Plotly writes an arrow's
    own text at its tail, where all three would pile up)."""
    x, y = point[0] * scale, point[1] * scale
    arrow = {
        "x": x,
        "y": y,
        "ax": 0,
        "ay": 0,
        "xref": "x",
        "yref": "y",
        "axref": "x",
        "ayref": "y",
        "text": "",
        "showarrow": True,
        "arrowhead": 3,
        "arrowsize": 1.2,
        "arrowwidth": 2.2,
        "arrowcolor": color,
    }
    label = {
        "x": x,
        "y": y,
        "xref": "x",
        "yref": "y",
        "text": text,
        "showarrow": False,
        "font": {"size": 11, "color": color},
        "xanchor": side,  # the estimate's name left of its head, the step's right: they often point alike
        "yanchor": "bottom" if y >= 0 else "top",
    }
    return [arrow, label]


def _bar(split: list[float]) -> list[dict]:
    total = sum(split) or 1.0
    shares = [part / total for part in split]
    names = ("full space", "surrogate subspace")
    return [
        {
            "type": "bar",
            "orientation": "h",
            "x": [share],
            "y": ["E‖ε‖²"],
            "name": name,
            "marker": {"color": color},
            "text": [f"{name} {100 * share:.0f} %"],
            "textposition": "inside",
            "insidetextanchor": "middle",
            "xaxis": "x2",
            "yaxis": "y2",
            "showlegend": False,
            "hoverinfo": "skip",
        }
        for name, share, color in zip(names, shares, (FULL_COLOR, SUBSPACE_COLOR), strict=True)
    ]


def plane_figure(plane: dict, title: str) -> dict:
    """The plane of one iteration as a Plotly figure (module docstring)."""
    samples = np.asarray(plane["samples"], float).reshape(-1, 2)
    pairs = len(samples) // 2
    reach = max(float(np.abs(samples).max(initial=0.0)), 2 * max(plane["axes"]), 1e-12)
    arrows = [a for a in (plane["surrogate"], plane["estimate"], plane["step"]) if a is not None]
    longest = max((math.hypot(*a) for a in arrows), default=0.0)
    scale = 0.9 * reach / longest if longest > 0 else 1.0
    contour_x, contour_y = ellipse(plane["axes"], plane.get("correlation", 0.0))
    traces = [
        {
            "type": "scatter",
            "mode": "lines",
            "x": contour_x,
            "y": contour_y,
            "fill": "toself",
            "fillcolor": ELLIPSE_COLOR,
            "line": {"color": SAMPLE_COLOR, "width": 1},
            "name": "1-σ of the sampling",
            "hoverinfo": "skip",
        },
        *[
            {
                "type": "scatter",
                "mode": "markers",
                "x": _short(points[:, 0]),
                "y": _short(points[:, 1]),
                "name": name,
                "marker": {"color": SAMPLE_COLOR, "size": 7, "symbol": symbol, "line": {"width": 1.5}},
            }
            for name, points, symbol in (
                ("θ+ε", samples[:pairs], "circle"),
                ("θ−ε", samples[pairs:], "circle-open"),
            )
        ],
        *_bar(plane["split"]),
    ]
    annotations = [
        *_arrow(plane["estimate"], scale, ESTIMATE_COLOR, "estimate", "right"),
        *_arrow(plane["step"], scale, STEP_COLOR, "step", "left"),
    ]
    if plane["surrogate"] is not None:
        annotations += _arrow(plane["surrogate"], scale, SURROGATE_COLOR, "surrogate", "right")
    annotations.append(
        {
            "text": f"arrows ×{scale:.3g}",
            "xref": "paper",
            "yref": "paper",
            "x": 1,
            "y": 0.2,
            "showarrow": False,
            "xanchor": "right",
            "font": {"size": 9, "color": "#777777"},
        }
    )
    figure_layout = layout(title, "", "plane", annotations=annotations, barmode="stack")
    figure_layout["xaxis"] = {
        "title": {"text": "e1: surrogate descent (θ units)" if plane["surrogate"] else "e1: estimate"},
        "range": [-1.1 * reach, 1.1 * reach],
        "zeroline": True,
        "anchor": "y",
    }
    figure_layout["yaxis"] = {
        "title": {"text": "e2: estimate ⊥ e1" if plane["surrogate"] else "e2: step ⊥ e1"},
        "range": [-1.1 * reach, 1.1 * reach],
        "scaleanchor": "x",
        "domain": [0.3, 1.0],
        "zeroline": True,
    }
    figure_layout["xaxis2"] = {"range": [0, 1], "visible": False, "anchor": "y2"}
    figure_layout["yaxis2"] = {"domain": [0.0, 0.09], "visible": False, "anchor": "x2"}
    figure_layout["showlegend"] = False  # the text under the plot says what is what
    figure_layout["margin"] = {"l": 50, "r": 10, "t": 34, "b": 10}
    return {"data": traces, "layout": figure_layout}


def plane_caption(curve: RunCurve, algo: str) -> str:
    """The numbers beside the picture: the iteration, α, and the angles between the arrows."""
    plane = curve.plane
    angles, split = plane["angles"], plane["split"]
    alpha = split[0] / sum(split) if sum(split) > 0 else 1.0
    parts = [f"**{ALGORITHM_LABELS.get(algo, algo)}**, iteration {curve.iterations[-1]}"]
    axes = plane["axes"]
    parts.append(f"1-σ ellipse {axes[0]:.2g} along e1, {axes[1]:.2g} along e2")
    if angles["surrogate_estimate"] is not None:
        parts.append(f"α in effect {alpha:.3g} · ∠(surrogate, estimate) {angles['surrogate_estimate']:.0f}°")
    if angles["estimate_step"] is not None:
        parts.append(f"∠(estimate, step) {angles['estimate_step']:.0f}°")
    if plane.get("step_in_plane") is not None:
        parts.append(f"{100 * plane['step_in_plane']:.0f} % of the step lies in this plane")
    return " · ".join(parts)


def plane_source(snapshot: Snapshot) -> tuple[RunCurve, str] | None:
    """The curve whose plane to draw: the Guided-ES leg while a race runs, else the current run."""
    race = snapshot.race
    if snapshot.racing and race is not None:
        for leg, curve in zip(race.plan.legs, race.curves, strict=True):
            if leg.algo == "guided":
                return curve, leg.algo
    if snapshot.runs:
        return snapshot.runs[-1], snapshot.config.algo
    return None


class SearchPlanePanel:
    """A tab of the learning panel (``panel``), beside the curves rather than over the 3D view; redrawn
    when a new iteration's plane arrives, at most every ``PLANE_INTERVAL_S`` (the refresher calls again
    within its period, so the newest plane is drawn soon after training pauses). The α slider stays in
    view on the right, so moving it and pressing Step shows the ellipse change."""

    def __init__(self, server: viser.ViserServer, panel: viser.PanelHandle):
        gui = server.gui
        with panel.add_tab("Search plane"):
            self.caption = gui.add_markdown("")
            self.plot = gui.add_plotly(FigureJSON(self._empty("waiting for the first iteration")), aspect=0.9)
            gui.add_markdown(EXPLANATION)
        self._drawn: tuple | None = None
        self._drawn_at = -math.inf

    @staticmethod
    def _empty(note: str) -> dict:
        figure_layout = layout("search plane", "", "plane", annotations=[waiting_note(note)])
        figure_layout["xaxis"]["visible"] = False
        figure_layout["yaxis"] = {"visible": False}
        return {"data": [], "layout": figure_layout}

    def refresh(self, snapshot: Snapshot) -> None:
        source = plane_source(snapshot)
        if source is None:
            return
        curve, algo = source
        key = (curve.number, len(curve.iterations), algo)
        if key == self._drawn or time.monotonic() - self._drawn_at < PLANE_INTERVAL_S:
            return
        self._drawn, self._drawn_at = key, time.monotonic()
        if curve.plane is None:
            note = (
                "compiling… the first iteration builds the simulator"
                if not curve.iterations
                else f"no search plane for {ALGORITHM_LABELS.get(algo, algo)}: Guided-ES and Vanilla-ES only"
            )
            self.caption.content = ""
            self.plot.figure = FigureJSON(self._empty(note))
            return
        title = f"search plane · #{curve.number} · it {curve.iterations[-1]}"
        self.plot.figure = FigureJSON(plane_figure(curve.plane, title))
        self.caption.content = plane_caption(curve, algo)
