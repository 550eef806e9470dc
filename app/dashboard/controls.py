"""The controls, built for each client with its own GUI handles (``client.gui``), so that a read-only
client's widgets can be disabled for it alone and what it sends changes only its own copy.

Every callback first asks the presenter gate about the client that sent the change; a refused change is
reverted in that client's widget and never reaches the session. Typed numbers are committed
``DEBOUNCE_S`` after the last keystroke (the browser sends every keystroke, and "0" on the way to "0.05"
is no setting to apply); values out of range are clamped with a notice, values the configuration rejects
are reverted with its reason. A client that disconnects has its uncommitted edits dropped.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import viser

from app.config import TrainConfig
from app.dashboard import rig_link
from app.dashboard.choices import ENVIRONMENTS, tuned_changes
from app.dashboard.classroom import Classroom, PresenterUnlock, add_join_folder
from app.dashboard.concepts_panel import add_concepts_folder
from app.dashboard.debounce import Debouncer
from app.dashboard.fields import (
    CHECKBOXES,
    CHOICES,
    NUMBERS,
    NumberSpec,
    bounded,
    config_changes,
    widget_value,
)
from app.dashboard.gate import PresenterGate
from app.dashboard.hints import hint
from app.dashboard.lesson import LessonProgress, apply_step, task_sentence
from app.dashboard.plots import escape_markdown
from app.dashboard.race import RACE_NOTE
from app.dashboard.relevance import show_what_applies
from app.dashboard.scene import SceneView, scene_legend
from app.dashboard.session import TrainingSession
from app.errors import ConfigError
from app.limits import REPLAY_SPEED

DEBOUNCE_S = 0.4
# Settings that take effect on the rig only once it answers: until then their widgets show the session's.
RIG_SETTINGS = ("backend", "gap")
NO_RUNS = "(no saved runs)"
LESSON_LINKS = " *The Concepts folder at the bottom explains every knob.*"


class ControlPanel:
    """One client's folders of controls, bound to the session's configuration."""

    def __init__(
        self,
        client: viser.ClientHandle,
        session: TrainingSession,
        gate: PresenterGate,
        *,
        scene: SceneView,
        on_change: Callable[[], None],
        address: str | None = None,
        lesson: LessonProgress | None = None,
        classroom: Classroom | None = None,
    ):
        self.client, self.session, self.gate = client, session, gate
        self.address = address  # where the client connected from: the gate limits guesses per address
        self.scene, self.on_change = scene, on_change
        self.lesson = lesson or LessonProgress()
        self.classroom = classroom or Classroom()
        self.inputs: dict[str, viser.GuiInputHandle] = {}
        self.controls: dict[str, viser.GuiInputHandle] = {}  # every control by name, buttons included
        self._shown: dict[str, Any] = {}  # what the last sync showed, per setting
        self._gated: list[viser.GuiInputHandle] = []
        self._typing = Debouncer(DEBOUNCE_S)
        self._context: tuple | None = None  # what the task line, legend and labels last showed
        # One batch: a viewer without the token never sees its controls enabled, even for a moment.
        with client.atomic():
            self._build(client.gui, session.config)
            self.set_authorised(gate.may_change(client.client_id))
        self._show_context(session.config)

    # Building --------------------------------------------------------------------------------------

    def _build(self, gui: viser.GuiApi, config: TrainConfig) -> None:
        self.task = gui.add_markdown(task_sentence(config), order=1.5)
        self.unlock = None
        if not self.gate.open:
            self.unlock = PresenterUnlock(
                gui,
                self.gate,
                address=self.address,
                order=2,
                on_unlocked=lambda: self.set_authorised(True),
                notify=self._notify,
            )
            self.controls["Unlock"] = self.unlock.button
            self.controls["token"] = self.unlock.token
        add_join_folder(gui, self.classroom, order=2.1)
        with gui.add_folder("Lesson", order=2.5):
            self.lesson_text = gui.add_markdown(self.lesson.markdown() + LESSON_LINKS)
            self._button(
                gui, "Next in the lesson", self._next_step, color="teal", icon=viser.Icon.PLAYER_TRACK_NEXT
            )
            self._button(gui, "Rewind the lesson", self._restart_lesson)
        with gui.add_folder("Run", order=3):
            for label, action, color in (
                ("Start", self.session.start, "green"),
                ("Pause", self.session.pause, "yellow"),
                ("Step", self.session.step, None),
                ("Reset", self.session.reset, None),
            ):
                self._button(gui, label, action, color=color)
            self._button(gui, "Race", self._race, color="violet")
        with gui.add_folder("Task", order=4):
            self._choice(gui, "environment", config, apply=self._choose_environment)
            self._choice(gui, "algo", config)
            self._number(gui, "seed", config)
            self._number(gui, "episodes_budget", config)
            self._checkbox(gui, "cma_diagonal", config)
        with gui.add_folder("Strategy", order=5):
            for name in ("alpha", "sigma", "beta", "lr", "pairs", "k"):
                self._number(gui, name, config)
            self._choice(gui, "optimizer", config)
            self._choice(gui, "surrogate", config)
            self._number(gui, "sim_steps", config)
            self._number(gui, "sim_lr", config)
            self._checkbox(gui, "toi", config)
        with gui.add_folder("Evaluation", order=6):
            self._choice(gui, "backend", config, apply=self._choose_backend)
            self._number(gui, "gap", config)
            self._register("port", gui.add_text("rig port", widget_value("port", config), hint=hint("port")))
            self._button(gui, "Connect", self._connect_rig)
            self.rig_status = gui.add_markdown(escape_markdown(rig_link.NOT_CONNECTED))
        self._build_view(gui)
        add_concepts_folder(gui, order=9)
        with gui.add_folder("Runs", order=8, expand_by_default=False):
            self.save_name = gui.add_text("save as", "my-run", hint=hint("save_name"))
            self._button(gui, "Save run", lambda: self.session.save_run(self.save_name.value))
            self.load_choice = gui.add_dropdown("run", (NO_RUNS,), hint=hint("run"))
            self._button(gui, "Load run", lambda: self.session.load_run(self.load_choice.value))
            self._gated += [self.save_name, self.load_choice]
            self.controls.update(save_name=self.save_name, run=self.load_choice)

    def _build_view(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("View", order=7):
            self.speed = gui.add_slider(
                "replay speed", REPLAY_SPEED.low, REPLAY_SPEED.high, 0.1, self.scene.speed, hint=hint("speed")
            )
            self.speed.on_update(self._guarded(self.speed, self._set_speed))
            self.overlay = gui.add_checkbox("overlay", self.scene.overlay, hint=hint("overlay"))
            self.overlay.on_update(self._guarded(self.overlay, self._set_overlay))
            self._gated += [self.speed, self.overlay]
            camera = gui.add_button("Frame camera", icon=viser.Icon.CAMERA, hint=hint("Frame camera"))
            camera.on_click(lambda _: self.scene.frame_camera(self.client))
            self.controls.update({"speed": self.speed, "overlay": self.overlay, "Frame camera": camera})
            self.legend = gui.add_markdown("")

    def _button(self, gui: viser.GuiApi, label: str, action: Callable[[], Any], **style: Any) -> None:
        button = gui.add_button(label, hint=hint(label), **style)
        self.controls[label] = button

        def clicked(event: viser.GuiEvent) -> None:
            if not self.gate.may_change(event.client_id):
                self._notify("Read-only", "enter the presenter token to change anything", "red")
                return
            try:
                action()
            except ConfigError as error:
                self._notify(f"{label} refused", str(error), "red")

        button.on_click(clicked)
        self._gated.append(button)

    def _number(self, gui: viser.GuiApi, name: str, config: TrainConfig) -> None:
        spec = NUMBERS[name]
        value = widget_value(name, config)
        kind = int if spec.integer else float
        if spec.slider:
            handle = gui.add_slider(
                spec.label, kind(spec.low), kind(spec.high), kind(spec.step), kind(value), hint=hint(name)
            )
        else:
            handle = gui.add_number(
                spec.label,
                kind(value),
                min=kind(spec.low),
                max=kind(spec.high),
                step=kind(spec.step),
                hint=hint(name),
            )
        handle.on_update(
            self._guarded(
                handle, lambda value: self._typing.call(name, lambda: self._commit_number(spec, value))
            )
        )
        self._register(name, handle)

    def _choice(
        self,
        gui: viser.GuiApi,
        name: str,
        config: TrainConfig,
        apply: Callable[[Any], None] | None = None,
    ) -> None:
        label, options = CHOICES[name]
        handle = gui.add_dropdown(label, options, initial_value=widget_value(name, config), hint=hint(name))
        handle.on_update(
            self._guarded(handle, apply or (lambda value: self._commit(name, config_changes(name, value))))
        )
        self._register(name, handle)

    def _checkbox(self, gui: viser.GuiApi, name: str, config: TrainConfig) -> None:
        handle = gui.add_checkbox(CHECKBOXES[name], widget_value(name, config), hint=hint(name))
        handle.on_update(self._guarded(handle, lambda value: self._commit(name, {name: bool(value)})))
        self._register(name, handle)

    def _register(self, name: str, handle: viser.GuiInputHandle) -> None:
        self.inputs[name] = handle
        self.controls[name] = handle
        self._shown[name] = handle.value
        self._gated.append(handle)

    # Callbacks -------------------------------------------------------------------------------------

    def _guarded(self, handle: viser.GuiInputHandle, apply: Callable[[Any], None]) -> Callable:
        def callback(event: viser.GuiEvent) -> None:
            if event.client_id is None:  # the server's own assignment (sync or revert), not a change
                return
            if not self.gate.may_change(event.client_id):
                # Revert this client's copy (and its disabled state, which a tampered page may have
                # cleared): the change never reaches the session.
                self.sync(self.session.config, revert=True)
                self.set_authorised(False)
                self._notify("Read-only", "enter the presenter token to change anything", "red")
                return
            apply(handle.value)

        return callback

    def _commit_number(self, spec: NumberSpec, typed: float) -> None:
        try:
            value, notice = bounded(spec, typed)
        except ConfigError as error:
            self._reject(error)
            return
        if notice is not None:
            self._notify("Clamped", notice, "yellow")
            self.inputs[spec.field].value = 0 if value is None else value
        self._commit(spec.field, {spec.field: value})

    def _commit(self, name: str, changes: dict[str, Any]) -> None:
        try:
            notices = self.session.update(**changes)
        except ConfigError as error:
            self._reject(error)
            return
        for notice in notices:
            self._notify("Adjusted", notice, "blue")
        if name in RIG_SETTINGS:
            self._show_session_value(name)
        self.on_change()

    def _show_session_value(self, name: str) -> None:
        """The session's value of ``name``, unless the user is still typing it."""
        if name in self._typing.pending():
            return
        value = widget_value(name, self.session.config)
        if self.inputs[name].value != value:
            self.inputs[name].value = value
        self._shown[name] = value

    def _choose_environment(self, shown: str) -> None:
        """A new environment comes with its tuned settings (app/experiments/protocol.py) for the current
        algorithm, as a new run; seed and episode budget stay."""
        if shown not in ENVIRONMENTS:
            self._reject(
                ConfigError(f"environment {shown!r} is invalid: must be one of {', '.join(ENVIRONMENTS)}")
            )
            return
        env, robot = ENVIRONMENTS[shown]
        self._commit("environment", tuned_changes(env, robot, self.session.config.algo))

    def _next_step(self) -> None:
        step = self.lesson.next_step()
        if step is None:
            self._notify("Lesson", "that was the last step: Rewind the lesson to begin again", "blue")
            return
        for notice in apply_step(step, self.session, self._set_overlay):
            self._notify("Adjusted", notice, "blue")
        self._notify(f"Lesson: {step.title}", step.watch, "teal")
        self.on_change()

    def _restart_lesson(self) -> None:
        self.lesson.restart()
        self.on_change()

    def _choose_backend(self, shown: str) -> None:
        """Choosing the rig connects to the port typed below, as Connect does."""
        changes = config_changes("backend", shown)
        if changes["backend"] == "hardware":
            changes["port"] = self._typed_port()
        self._commit("backend", changes)

    def _connect_rig(self) -> None:
        self.session.connect_rig(self._typed_port())
        self.on_change()

    def _typed_port(self) -> str | None:
        return self.inputs["port"].value.strip() or None

    def _reject(self, error: ConfigError) -> None:
        self._notify("Rejected", str(error), "red")
        self.sync(self.session.config, revert=True)

    def _race(self) -> None:
        self.session.race()  # ConfigError (on the rig) is shown by the button's handler
        self._notify("Race", RACE_NOTE, "violet")
        self.on_change()

    def _set_speed(self, value: float) -> None:
        self.scene.speed = REPLAY_SPEED.clamp(float(value))
        self.on_change()

    def _set_overlay(self, value: bool) -> None:
        self.scene.overlay = bool(value)
        self.on_change()

    def _notify(self, title: str, body: str, color: str) -> None:
        if not self._typing.closed:
            self.client.add_notification(title, body, auto_close_seconds=6.0, color=color)

    # Kept in step with the session (called by the dashboard's refresher) -----------------------------

    def sync(self, config: TrainConfig, *, revert: bool = False) -> None:
        """Show what changed in ``config`` (and the scene's settings) since the last sync.

        Only changes are pushed: a widget the user is editing, whose new value is still on its way to the
        session, keeps it. ``revert`` resets every widget to the session's value (a refused change)."""
        handles = {**self.inputs, "speed": self.speed, "overlay": self.overlay}
        values = {name: widget_value(name, config) for name in self.inputs}
        values.update(speed=self.scene.speed, overlay=self.scene.overlay)
        typing = self._typing.pending()
        for name, handle in handles.items():
            value = values[name]
            if revert or (value != self._shown.get(name) and name not in typing):
                handle.value = value
                self._shown[name] = value
        self._show_context(config)

    def _show_context(self, config: TrainConfig) -> None:
        """The task sentence, the lesson's step, the legend, which controls apply and their labels."""
        racers = tuple(policy.config.algo for policy in self.session.latest_policies() if policy.label)
        context = (config, self.lesson.done, self.scene.overlay, racers)
        if context == self._context or self._typing.closed:
            return
        self._context = context
        self.task.content = task_sentence(config)
        self.lesson_text.content = self.lesson.markdown() + LESSON_LINKS
        self.legend.content = scene_legend(config, overlay=self.scene.overlay, racers=racers)
        show_what_applies(self.controls, config)

    def restore_numbers(self) -> None:
        """Send every number box its value again, unless it is being typed: a box holding text that is no
        number ("abc", "nan", nothing) sends the server nothing, so only this brings the value back.
        Presenters only (read-only boxes cannot be typed into); the refresher calls it every few seconds."""
        if self._typing.closed or not self.gate.may_change(self.client.client_id):
            return
        typing = self._typing.pending()
        for name, handle in self.inputs.items():
            value = handle.value
            if name in NUMBERS and name not in typing and isinstance(value, (int, float)):
                handle.value = value + 1 if isinstance(value, int) else math.nextafter(value, math.inf)
                handle.value = value  # viser sends only changes: the detour makes it send this one

    def show_rig(self, line: str) -> None:
        content = escape_markdown(line)
        if self.rig_status.content != content:
            self.rig_status.content = content

    def show_runs(self, names: list[str]) -> None:
        options = tuple(names) or (NO_RUNS,)
        if self.load_choice.options != options:
            self.load_choice.options = options

    def set_authorised(self, authorised: bool) -> None:
        for handle in self._gated:
            handle.disabled = not authorised
        if self.unlock is not None:
            self.unlock.folder.visible = not authorised

    def close(self) -> None:
        """The client left: drop its edits that were still being typed."""
        self._typing.close()
