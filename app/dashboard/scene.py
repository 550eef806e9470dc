"""The 3D scene, shared by every client: the pendulum rig or the mass-spring robot replaying the latest
centroid's rollout in a loop at real-time speed (times the speed slider), with the ghost of the overlay;
during a race, every leg's centroid side by side in its method's colour.

Its own thread advances the replay clock and sends one batch of node updates per tick (``FPS`` a second);
new rollouts arrive from the ``ReplayWorker`` and replace the old ones without restarting the clock, so
the motion stays continuous. The drawings (``pendulum_drawing``, ``robot_drawing``) say where the camera
must be to frame them; a new drawing moves every camera there, and "Frame camera" moves one client's.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser

from app.config import TrainConfig
from app.dashboard.camera import DEFAULT_ASPECT, CameraPose, side_view
from app.dashboard.candidate_drawing import CHEAPER, DEARER
from app.dashboard.pendulum_drawing import (
    TARGET_COLOR,
    TORQUE_COLOR,
    TRAIL_COLOR,
    PendulumDrawing,
    RacePendulums,
)
from app.dashboard.race import RACE_COLORS
from app.dashboard.robot_drawing import CONTRACTING, EXTENDING, PASSIVE, RaceRobots, RobotDrawing
from app.dashboard.rollouts import LegReplay, ReplayPair, ReplayWorker, at_rest
from app.dashboard.session import TrainingSession

# Scene updates per second. viser's browser client keeps redrawing for 250 ms after each update, so
# any rate above 4 Hz already has it redrawing continuously: the rate costs the server little and the
# browser nothing more. Speed 0 freezes the replay and stops the updates (for a laptop without a GPU,
# whose browser would otherwise spend a core on rendering).
FPS = 40.0
Drawing = PendulumDrawing | RobotDrawing | RacePendulums | RaceRobots


def _swatch(color, text: str, mark: str = "━━") -> str:
    red, green, blue = (int(c) for c in color)
    return f'<span style="color:rgb({red},{green},{blue});font-weight:bold">{mark}</span> {text}'


def scene_legend(config: TrainConfig, *, overlay: bool, racers: tuple[str, ...] = ()) -> str:
    """What the colours of the 3D scene mean, as HTML for a markdown widget."""
    if racers:
        from app.dashboard.choices import ALGORITHM_LABELS

        model = "the reality model" if config.evaluation_backend == "reality" else "the simulator"
        return f"**Race** on {model} · " + " · ".join(
            _swatch(RACE_COLORS[algo], ALGORITHM_LABELS[algo], "■") for algo in racers
        )
    ghost_model = "the reality model" if config.evaluation_backend == "drs" else "the simulator"
    ghost = (
        f"ghost (faint, behind): the same policy on {ghost_model}" if overlay else "tick overlay for a ghost"
    )
    stepped = (
        f"after Step, thin lines: the 2P perturbed policies θ ± ε, {_swatch(CHEAPER, 'cheaper')} or "
        f"{_swatch(DEARER, 'dearer')} than the centroid"
    )
    if config.env == "pendulum":
        parts = [
            _swatch(TARGET_COLOR, "target energy (at rest, horizontal)"),
            _swatch(TORQUE_COLOR, "energy now (bar, left) and motor torque (arc; full = ⅓ of gravity's)"),
            _swatch(TRAIL_COLOR, "the tip's last 0.4 s"),
            ghost,
            stepped,
        ]
    else:
        parts = [
            _swatch(EXTENDING, "spring extending"),
            _swatch(CONTRACTING, "contracting"),
            _swatch(PASSIVE, "passive"),
            "floor marks every 10 cm; the camera follows the robot",
            ghost,
            stepped,
        ]
    return "**Scene** · " + " · ".join(parts)


class SceneView:
    """Draws the session's environment and animates the replay in its own thread."""

    def __init__(self, server: viser.ViserServer, session: TrainingSession, replays: ReplayWorker):
        self.server, self.session, self.replays = server, session, replays
        self.speed = 1.0  # replay seconds per wall-clock second, set by the speed slider
        self._stop = threading.Event()
        self.updates_sent = 0  # scene updates (one batch per tick) since start; read by the benchmark
        self._drawing: Drawing | None = None
        self._at_rest: ReplayPair | None = None
        self._framed_aspects: dict[int, float] = {}  # client id -> the aspect its camera was framed for
        self._thread = threading.Thread(target=self._run, name="scene-replay", daemon=True)

    def start(self) -> None:
        # Shadows would double every frame's rendering for a scene that needs none to be read.
        self.server.scene.configure_default_lights(cast_shadow=False)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def overlay(self) -> bool:
        """Whether the other model is drawn as a ghost (the worker then computes its rollout too)."""
        return self.replays.overlay.is_set()

    @overlay.setter
    def overlay(self, shown: bool) -> None:
        if shown:
            self.replays.overlay.set()
        else:
            self.replays.overlay.clear()

    @property
    def drawing(self) -> Drawing | None:
        """What is drawn now (its ``camera`` frames it; a robot's ``drawn_points`` are where it is)."""
        return self._drawing

    def camera_pose(self, aspect: float = DEFAULT_ASPECT) -> CameraPose:
        """Where a camera of ``aspect`` must be to frame what is drawn."""
        drawing = self._drawing
        if drawing is None:
            return side_view((0.0, 0.0, 0.3), 1.0, fraction=0.5)
        base = drawing.camera
        if abs(aspect - DEFAULT_ASPECT) < 1e-3:
            return base
        # Same look-at and direction; the distance scaled so the framed width is the same fraction.
        look_at, position = np.asarray(base.look_at), np.asarray(base.position)
        scaled = look_at + (position - look_at) * DEFAULT_ASPECT / aspect
        return CameraPose(tuple(scaled), base.look_at, base.fov)

    def frame_camera(self, client: viser.ClientHandle) -> None:
        """Point ``client``'s camera at what is drawn, at that client's aspect ratio."""
        try:
            aspect = client.camera.aspect
        except (AssertionError, ZeroDivisionError):  # the client has not reported its canvas yet
            aspect = DEFAULT_ASPECT
        else:
            self._framed_aspects[client.client_id] = aspect
        _aim(client, self.camera_pose(aspect))

    def follow_aspect(self, client: viser.ClientHandle) -> None:
        """Frame ``client``'s camera again whenever its canvas takes a new shape: a new page starts with
        the camera framed for ``DEFAULT_ASPECT``, and a window narrower or wider than 1280 × 760, a panel
        laid out late or a resized window would otherwise leave the robot too small or cut off. Orbiting
        keeps the aspect, so the user's own view is left alone."""

        def reported(camera: viser.CameraHandle) -> None:
            framed = self._framed_aspects.get(client.client_id)
            if framed is None or abs(camera.aspect - framed) > 0.01 * framed:
                self.frame_camera(client)

        client.camera.on_update(reported)

    def forget(self, client: viser.ClientHandle) -> None:
        self._framed_aspects.pop(client.client_id, None)

    def _run(self) -> None:
        clock, last = 0.0, time.monotonic()
        next_tick = last
        shown: object = None
        while not self._stop.wait(max(0.0, next_tick - time.monotonic())):
            now = time.monotonic()
            # A fixed schedule, so wake-up delays do not add up; after a long stall, start afresh.
            next_tick = max(next_tick + 1.0 / FPS, now)
            clock, last = clock + (now - last) * self.speed, now
            content, key = self._current_content()
            if self._drawing is None or self._drawing.key != key:
                self._rebuild(key, content)
                shown = None
            if self.speed == 0 and content is shown:
                continue
            with self.server.atomic():
                self._drawing.draw(content, clock, labels_changed=content is not shown)
            shown = content
            self.updates_sent += 1
        if self._drawing is not None:
            self._drawing.remove()

    def _current_content(self) -> tuple[ReplayPair | tuple[LegReplay, ...], tuple]:
        """The race legs' replays while a race is drawn, else the latest rollouts if they show the chosen
        environment, else that environment at rest; and the key of the drawing that shows it."""
        legs = self.replays.latest_race()
        if legs is not None:
            replay = legs[0].replay
            return legs, (replay.env, None if replay.env == "pendulum" else replay.robot, len(legs))
        config = self.session.config
        pair = self.replays.latest()
        if pair is None or _replay_key(pair) != _config_key(config):
            if self._at_rest is None or _replay_key(self._at_rest) != _config_key(config):
                self._at_rest = at_rest(config)
            pair = self._at_rest
        return pair, (*_config_key(config), 1)

    def _rebuild(self, key: tuple, content: ReplayPair | tuple[LegReplay, ...]) -> None:
        if self._drawing is not None:
            self._drawing.remove()
        scene = self.server.scene
        env, robot, count = key
        if count > 1:
            self._drawing = (
                RacePendulums(scene, content, RACE_COLORS)
                if env == "pendulum"
                else RaceRobots(scene, robot, content, RACE_COLORS)
            )
        else:
            self._drawing = PendulumDrawing(scene) if env == "pendulum" else RobotDrawing(scene, robot)
        pose = self._drawing.camera
        self.server.initial_camera.position = pose.position
        self.server.initial_camera.look_at = pose.look_at
        self.server.initial_camera.fov = pose.fov
        for client in self.server.get_clients().values():
            self.frame_camera(client)


def _aim(client: viser.ClientHandle, pose: CameraPose) -> None:
    try:
        client.camera.position  # noqa: B018  (asserts that the client has reported its camera)
    except AssertionError:
        return  # a client still connecting gets the initial camera
    with client.atomic():
        client.camera.fov = pose.fov
        client.camera.position = pose.position
        client.camera.look_at = pose.look_at
        client.camera.up_direction = (0.0, 0.0, 1.0)


def _config_key(config: TrainConfig) -> tuple[str, str | None]:
    return ("pendulum", None) if config.env == "pendulum" else ("mass-spring", config.robot)


def _replay_key(pair: ReplayPair) -> tuple[str, str | None]:
    replay = pair.solid
    return ("pendulum", None) if replay.env == "pendulum" else ("mass-spring", replay.robot)
