"""The learning panel, shared by every client: a stats table, "Clear plots", the race (its own plot, the
standings while it runs, the result card when it ends), one cost plot per environment (current first),
the surrogate–ES cosine and the events box.

The dashboard's refresher thread calls ``refresh``; neither the training thread nor the scene's thread
ever serialises a figure. Texts are sent only when they change, and a plot only when its curves grew, at
most every ``PLOT_INTERVAL_S`` (at once when a run, a marker or its first point appears), and each plot is
bounded in size (``app.dashboard.curves``): what every viewer receives per second stays flat over a run.
"""

from __future__ import annotations

import math
import threading
import time

import viser

from app.dashboard.choices import BACKEND_SHORT_NAMES, ENVIRONMENTS
from app.dashboard.curves import FigureJSON, Shown, cosine_figure, cost_figure, layout, run_color
from app.dashboard.gate import PresenterGate
from app.dashboard.race_panel import race_figure, standings_markdown
from app.dashboard.runs import RunCurve
from app.dashboard.state import Event, Snapshot, Status

PLOT_INTERVAL_S = 1.0
EVENTS_SHOWN = 10
PANEL_WIDTH = 460
MARKDOWN_SPECIALS = "\\`*_{}[]()#+-.!|<>"
CLEAR_HINT = (
    "Hide every curve drawn so far, from every plot (the runs and their logs stay on disk); the "
    "current run goes on drawing from here."
)


def escape_markdown(text: str) -> str:
    return "".join(f"\\{char}" if char in MARKDOWN_SPECIALS else char for char in text)


def stats_markdown(status: Status, current: RunCurve | None = None) -> str:
    """The current run's counters; its best cost on each evaluation backend it has used."""
    best = current.best_by_backend() if current is not None else {}
    if not best and math.isfinite(status.best_cost):
        best = {"": status.best_cost}
    best_rows = [
        (
            f"best cost · {BACKEND_SHORT_NAMES.get(backend, backend)}" if backend else "best cost",
            f"{cost:.5g}",
        )
        for backend, cost in best.items()
    ] or [("best cost", "–")]
    rows = [
        ("run", f"#{status.run}" if status.run else "–"),
        ("iteration", status.iterations),
        ("episodes", status.episodes),
        ("simulator rollouts", status.sim_rollouts),
        *best_rows,
        ("iterations/s", f"{status.iterations_per_second:.2f}"),
        ("dropped surrogates", status.dropped_surrogates),
        ("config version", status.config_version),
    ]
    if len(rows) % 2:
        rows.append(("", ""))
    half = len(rows) // 2
    lines = [f"| {a} | {b} | {c} | {d} |" for (a, b), (c, d) in zip(rows[:half], rows[half:], strict=True)]
    return "| | | | |\n|---|---|---|---|\n" + "\n".join(lines)


def events_markdown(events: tuple[Event, ...]) -> str:
    if not events:
        return "*No events yet.*"
    lines = []
    for event in reversed(events[-EVENTS_SHOWN:]):
        where = f"#{event.run}" + (f" · it {event.iteration}" if event.iteration is not None else "")
        lines.append(f"- **{where}** {escape_markdown(event.text)}")
    return "**Events** (newest first)\n\n" + "\n".join(lines)


def empty_figure(title: str) -> FigureJSON:
    return FigureJSON({"data": [], "layout": layout(title, "episodes", title)})


class _Plot:
    """A plotly element redrawn when what it shows changed, at most every ``PLOT_INTERVAL_S`` unless the
    change is structural (a run, a marker, a first point)."""

    def __init__(self, handle: viser.GuiPlotlyHandle):
        self.handle = handle
        self.shape: tuple | None = None
        self.structure: tuple | None = None
        self.drawn_at = -math.inf

    def due(self, shape: tuple, structure: tuple) -> bool:
        if shape == self.shape:
            return False
        return structure != self.structure or time.monotonic() - self.drawn_at >= PLOT_INTERVAL_S

    def draw(self, figure: dict, shape: tuple, structure: tuple) -> None:
        self.handle.figure = FigureJSON(figure)
        self.shape, self.structure, self.drawn_at = shape, structure, time.monotonic()


def _shape(shown: list[Shown]) -> tuple:
    return tuple((s.curve.number, s.start, len(s.curve.costs), s.curve.label) for s in shown)


def _structure(shown: list[Shown], compiling: bool) -> tuple:
    return (
        compiling,
        tuple((s.curve.number, s.start, bool(s.curve.costs), len(s.curve.markers)) for s in shown),
    )


def _status_curve(snapshot: Snapshot) -> RunCurve | None:
    """The curve of the run the status describes (a race leg's while racing)."""
    race_curves = snapshot.race.curves if snapshot.race is not None else ()
    return next((c for c in (*snapshot.runs, *race_curves) if c.number == snapshot.status.run), None)


class LearningPanel:
    """A panel docked left: stats, Clear plots, the race, the cost plots, the cosine and the events."""

    def __init__(self, server: viser.ViserServer, gate: PresenterGate | None = None):
        gui = server.gui
        self.gate = gate or PresenterGate()
        self.panel = gui.add_panel()
        with self.panel.add_tab("Learning"):
            self.stats = gui.add_markdown("")
            self.clear = gui.add_button("Clear plots", hint=CLEAR_HINT)
            self.race_text = gui.add_markdown("", visible=False)
            self.race = _Plot(gui.add_plotly(empty_figure("race"), aspect=1.05, visible=False))
            self.costs = {
                label: _Plot(gui.add_plotly(empty_figure(label), aspect=1.05, visible=False))
                for label in ENVIRONMENTS
            }
            self.cosine = _Plot(gui.add_plotly(empty_figure("cosine"), aspect=1.6, visible=False))
            self.events = gui.add_markdown("")
        self.panel.dock_left()
        self.panel.set_width(PANEL_WIDTH)
        self._orders = {label: plot.handle.order for label, plot in self.costs.items()}
        self._texts: dict[int, str] = {}
        self._starts: dict[int, int] = {}  # run number → index of its first point still shown
        self._cleared_race: object | None = None  # the plan of a finished race that was cleared
        self._clear_requested = threading.Event()
        self.clear.on_click(self._clear_clicked)

    def _clear_clicked(self, event: viser.GuiEvent) -> None:
        if not self.gate.may_change(event.client_id):
            event.client.add_notification(
                "Only the presenter can clear the plots", "enter the presenter token first", color="red"
            )
            return
        self._clear_requested.set()

    def _text(self, handle: viser.GuiMarkdownHandle, content: str) -> None:
        """Set a markdown's content only when it changed (an unchanged one is no message to send)."""
        if self._texts.get(id(handle)) != content:
            handle.content = self._texts[id(handle)] = content

    def refresh(self, snapshot: Snapshot, env_label: str) -> None:
        if self._clear_requested.is_set():
            self._clear_requested.clear()
            self._clear(snapshot)
        self._text(self.stats, stats_markdown(snapshot.status, _status_curve(snapshot)))
        self._text(self.events, events_markdown(snapshot.events))
        self._refresh_race(snapshot)
        self._refresh_costs(snapshot, env_label)

    def _clear(self, snapshot: Snapshot) -> None:
        for curve in snapshot.runs:
            self._starts[curve.number] = len(curve.costs)
        race = snapshot.race
        if race is not None and race.finished:
            self._cleared_race = race.plan

    def _shown(self, curves: tuple[RunCurve, ...], env_label: str) -> list[Shown]:
        """The curves of ``env_label`` that still have points to show after a clear (the newest run's
        always, so that a fresh run shows its compiling note)."""
        shown = []
        for index, curve in enumerate(curves):
            start = self._starts.get(curve.number, 0)
            newest = index == len(curves) - 1
            if curve.env_label == env_label and (start < len(curve.costs) or newest):
                shown.append(Shown(curve, run_color(curve.number), start))
        return shown

    def _refresh_costs(self, snapshot: Snapshot, env_label: str) -> None:
        current = snapshot.runs[-1] if snapshot.runs else None
        slots = sorted(self._orders.values())
        for slot, label in zip(slots, sorted(self.costs, key=lambda label: label != env_label), strict=True):
            plot = self.costs[label]
            shown = self._shown(snapshot.runs, label)
            visible = label == env_label or bool(shown)
            if plot.handle.visible != visible:
                plot.handle.visible = visible
            if visible and plot.handle.order != slot:
                plot.handle.order = slot  # the current environment's plot first
            if not visible:
                continue
            compiling = label == env_label and (current is None or not current.costs) and not snapshot.racing
            shape, structure = (_shape(shown), compiling), _structure(shown, compiling)
            if plot.due(shape, structure):
                plot.draw(cost_figure(shown, label, compiling=compiling), shape, structure)
        shown = self._shown(snapshot.runs, env_label)
        shape = _shape(shown)
        has_cosines = any(c is not None for s in shown for c in s.curve.cosines)
        if self.cosine.handle.visible != has_cosines:
            self.cosine.handle.visible = has_cosines  # Vanilla-ES and CMA-ES have no surrogate
        structure = _structure(shown, False)  # a new marker is drawn at once, as on the cost plot
        if has_cosines and self.cosine.due(shape, structure):
            self.cosine.draw(cosine_figure(shown, env_label), shape, structure)

    def _refresh_race(self, snapshot: Snapshot) -> None:
        race = snapshot.race
        visible = race is not None and race.plan is not self._cleared_race
        if self.race.handle.visible != visible:
            self.race.handle.visible = self.race_text.visible = visible
        if not visible:
            return
        self._text(self.race_text, race.card if race.finished else standings_markdown(race))
        shown = [Shown(curve, "") for curve in race.curves]
        shape = (id(race.plan), race.finished, _shape(shown))
        structure = (id(race.plan), race.finished, _structure(shown, False))
        if self.race.due(shape, structure):
            self.race.draw(race_figure(race), shape, structure)
