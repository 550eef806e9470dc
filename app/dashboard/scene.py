"""The 3D scene, shared by every client: the pendulum rig or the mass-spring robot replaying the latest
centroid's rollout in a loop at real-time speed (times the speed slider), with the ghost of the overlay.

Its own thread advances the replay clock and sends one batch of node updates per tick (``FPS`` a second);
new rollouts arrive from the ``ReplayWorker`` and replace the old ones without restarting the clock, so
the motion stays continuous. z is up; the robots' 2D plane (x, y) is drawn as (x, 0, y).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import trimesh
import viser

from app.config import TrainConfig
from app.dashboard.rollouts import Replay, ReplayPair, ReplayWorker, at_rest
from app.dashboard.session import TrainingSession
from sims.pendulum_model import DEFAULT_MODEL
from sims.robots import GOAL, GROUND_HEIGHT, get_robot

# Scene updates per second. viser's browser client keeps redrawing for 250 ms after each update, so
# any rate above 4 Hz already has it redrawing continuously: the rate costs the server little and the
# browser nothing more. Speed 0 freezes the replay and stops the updates (for a laptop without a GPU,
# whose browser would otherwise spend a core on rendering).
FPS = 40.0
PIVOT_HEIGHT = 0.45
# The identified rig is a uniform rod: its centre of mass (0.155 m) lies at half its length.
ROD_LENGTH = 2 * DEFAULT_MODEL.com_distance
TRAIL_STEPS = 40  # 0.4 s of the tip's path at the pendulum's 10 ms step
GHOST_DEPTH = 0.09  # the pendulum's ghost swings this far behind the solid one, over the same pivot
GHOST_LANE = 0.22  # the robot's ghost walks in a lane of its own behind the solid one
BACKGROUND = np.array([245, 245, 245])
TRAIL_COLOR = np.array([240, 120, 20])
EXTENDING, CONTRACTING, PASSIVE = np.array([220, 40, 40]), np.array([40, 90, 230]), np.array([150, 150, 150])
MASS_RADIUS = 0.009
# (position, look_at) framing each environment; aimed right of centre, since the control panel floats
# over the right of the canvas.
CAMERAS = {
    "pendulum": ((0.2, -1.25, PIVOT_HEIGHT + 0.12), (0.2, 0.0, PIVOT_HEIGHT - 0.08)),
    "mass-spring": ((0.72, -0.9, 0.62), (0.72, GHOST_LANE / 2, 0.12)),
}


def _about_y(angle: float) -> np.ndarray:
    """wxyz of a rotation by ``angle`` about +y."""
    return np.array([math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0])


class PendulumDrawing:
    """Base, motor, rod and bob at the rig's dimensions, the tip's fading trail, the target level."""

    def __init__(self, scene: viser.SceneApi):
        self.key = ("pendulum", None)
        self.root = scene.add_frame("/pendulum", show_axes=False)
        scene.add_box("/pendulum/base", (70, 70, 80), (0.22, 0.16, 0.02), position=(0, 0, 0.01))
        scene.add_box(
            "/pendulum/post", (90, 90, 100), (0.03, 0.03, PIVOT_HEIGHT), position=(0, 0.07, PIVOT_HEIGHT / 2)
        )
        scene.add_cylinder(
            "/pendulum/motor",
            0.028,
            0.06,
            (40, 40, 45),
            wxyz=(math.sqrt(0.5), math.sqrt(0.5), 0, 0),
            position=(0, 0.035, PIVOT_HEIGHT),
        )
        reach = ROD_LENGTH + 0.06
        target = np.array([[[-reach, 0.0, PIVOT_HEIGHT], [reach, 0.0, PIVOT_HEIGHT]]])
        scene.add_line_segments("/pendulum/target", target, (30, 160, 60), thickness=0.003)
        scene.add_label(
            "/pendulum/target/label", "target energy (horizontal)", position=(-reach, 0, PIVOT_HEIGHT + 0.03)
        )
        self.solid = self._arm(scene, "/pendulum/solid", 0.0, (200, 60, 30), None)
        self.ghost = self._arm(scene, "/pendulum/ghost", GHOST_DEPTH, (80, 110, 200), 0.35)
        self.solid_label = scene.add_label(
            "/pendulum/solid_label", "", position=(-reach, 0, PIVOT_HEIGHT - ROD_LENGTH - 0.05)
        )
        self.ghost_label = scene.add_label(
            "/pendulum/ghost_label", "", position=(-reach, 0, PIVOT_HEIGHT - ROD_LENGTH - 0.1)
        )
        segments = np.zeros((TRAIL_STEPS - 1, 2, 3))
        self.trail = scene.add_line_segments("/pendulum/trail", segments, TRAIL_COLOR, thickness=0.005)

    @staticmethod
    def _arm(
        scene: viser.SceneApi, name: str, depth: float, color: tuple, opacity: float | None
    ) -> viser.FrameHandle:
        arm = scene.add_frame(name, show_axes=False, position=(0.0, depth, PIVOT_HEIGHT))
        scene.add_box(
            f"{name}/rod", color, (ROD_LENGTH, 0.012, 0.012), position=(ROD_LENGTH / 2, 0, 0), opacity=opacity
        )
        scene.add_icosphere(f"{name}/bob", 0.022, color, position=(ROD_LENGTH, 0, 0), opacity=opacity)
        scene.add_icosphere(f"{name}/hub", 0.014, (60, 60, 60), opacity=opacity)
        return arm

    def draw(self, pair: ReplayPair, clock: float, labels_changed: bool) -> None:
        frame = int(clock / pair.solid.dt) % pair.solid.steps
        angles = pair.solid.angles
        # q is measured from the horizontal, counter-clockwise in the swing plane (x, z): a rotation
        # about +y turns x toward -z, hence the minus sign.
        self.solid.wxyz = _about_y(-float(angles[frame]))
        recent = angles[max(0, frame - TRAIL_STEPS + 1) : frame + 1]
        tips = np.stack(
            [ROD_LENGTH * np.cos(recent), np.zeros_like(recent), PIVOT_HEIGHT + ROD_LENGTH * np.sin(recent)],
            -1,
        )
        if len(tips) < 2:
            tips = np.repeat(tips[:1], 2, axis=0)
        segments = np.zeros((TRAIL_STEPS - 1, 2, 3)) + tips[-1]
        segments[-(len(tips) - 1) :] = np.stack([tips[:-1], tips[1:]], axis=1)
        fade = np.linspace(0.0, 1.0, TRAIL_STEPS)[:, None]
        colors = (BACKGROUND * (1 - fade) + TRAIL_COLOR * fade).astype(np.uint8)
        self.trail.points = segments
        self.trail.colors = np.stack([colors[:-1], colors[1:]], axis=1)
        self.ghost.visible = pair.ghost is not None
        if pair.ghost is not None:
            self.ghost.wxyz = _about_y(-float(pair.ghost.angles[frame % pair.ghost.steps]))
        if labels_changed:
            self.solid_label.text = _caption(pair.solid, "solid")
            self.ghost_label.text = _caption(pair.ghost, "ghost") if pair.ghost is not None else ""

    def remove(self) -> None:
        self.root.remove()


class MassSpringDrawing:
    """The robot's masses as spheres, springs coloured by actuation, the ground and the goal."""

    def __init__(self, scene: viser.SceneApi, robot_name: str):
        self.key = ("mass-spring", robot_name)
        robot = get_robot(robot_name)
        self.anchors = robot.anchors
        self.root = scene.add_frame("/robot", show_axes=False)
        scene.add_box(
            "/robot/ground",
            (190, 180, 160),
            (1.9, 0.4, 0.02),
            position=(0.6, GHOST_LANE / 2, GROUND_HEIGHT - 0.01),
        )
        scene.add_icosphere("/robot/goal", 0.014, (30, 160, 60), position=(GOAL[0], 0.0, GOAL[1]))
        pole = np.array([[[GOAL[0], 0.0, GROUND_HEIGHT], [GOAL[0], 0.0, GOAL[1]]]])
        scene.add_line_segments("/robot/goal_pole", pole, (30, 160, 60), thickness=0.003)
        scene.add_label("/robot/goal_label", "goal", position=(GOAL[0], 0.0, GOAL[1] + 0.03))
        sphere = trimesh.creation.icosphere(subdivisions=2, radius=MASS_RADIUS)
        self.parts = {}
        for name, depth, opacity in (("solid", 0.0, None), ("ghost", GHOST_LANE, 0.35)):
            group = scene.add_frame(f"/robot/{name}", show_axes=False, position=(0.0, depth, 0.0))
            rest = self._to_3d(np.asarray(robot.points))
            masses = scene.add_batched_meshes_simple(
                f"/robot/{name}/masses",
                sphere.vertices,
                sphere.faces,
                batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (robot.n_points, 1)),
                batched_positions=rest,
                batched_colors=(60, 60, 70),
                opacity=opacity,
            )
            springs = scene.add_line_segments(
                f"/robot/{name}/springs", self._segments(rest), PASSIVE, thickness=0.007
            )
            label = scene.add_label(f"/robot/{name}/label", "", position=(0.05, 0.0, 0.36))
            self.parts[name] = (group, masses, springs, label)

    @staticmethod
    def _to_3d(points: np.ndarray) -> np.ndarray:
        return np.stack([points[:, 0], np.zeros(len(points)), points[:, 1]], axis=-1)

    def _segments(self, points_3d: np.ndarray) -> np.ndarray:
        return np.stack([points_3d[self.anchors[0]], points_3d[self.anchors[1]]], axis=1)

    def draw(self, pair: ReplayPair, clock: float, labels_changed: bool) -> None:
        frame = int(clock / pair.solid.dt) % pair.solid.steps
        for name, replay in (("solid", pair.solid), ("ghost", pair.ghost)):
            group, masses, springs, label = self.parts[name]
            group.visible = replay is not None
            if replay is None:
                continue
            step = frame % replay.steps
            points = self._to_3d(replay.points[step])
            stretch = replay.stretch[step][:, None]
            colors = np.where(
                stretch > 0,
                PASSIVE + (EXTENDING - PASSIVE) * stretch,
                PASSIVE + (PASSIVE - CONTRACTING) * stretch,
            )
            if name == "ghost":
                colors = colors + (BACKGROUND - colors) * 0.55
            masses.batched_positions = points
            springs.points = self._segments(points)
            springs.colors = np.repeat(colors.astype(np.uint8)[:, None], 2, axis=1)
            if labels_changed:
                label.text = _caption(replay, name)

    def remove(self) -> None:
        self.root.remove()


def _caption(replay: Replay, role: str) -> str:
    if math.isnan(replay.cost):
        return f"{role}: {replay.source}"
    return f"{role}: {replay.source} · cost {replay.cost:.4g}"


class SceneView:
    """Draws the session's environment and animates the replay in its own thread."""

    def __init__(self, server: viser.ViserServer, session: TrainingSession, replays: ReplayWorker):
        self.server, self.session, self.replays = server, session, replays
        self.speed = 1.0  # replay seconds per wall-clock second, set by the speed slider
        self._stop = threading.Event()
        self.updates_sent = 0  # scene updates (one batch per tick) since start; read by the benchmark
        self._drawing: PendulumDrawing | MassSpringDrawing | None = None
        self._at_rest: ReplayPair | None = None
        self._thread = threading.Thread(target=self._run, name="scene-replay", daemon=True)

    def start(self) -> None:
        # Shadows would double every frame's rendering for a scene that needs none to be read.
        self.server.scene.configure_default_lights(cast_shadow=False)
        self.server.scene.add_grid(
            "/grid", 2.0, 2.0, cell_size=0.1, section_size=0.5, position=(0.3, 0.0, 0.0)
        )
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

    def frame_camera(self, client: viser.ClientHandle) -> None:
        """Point ``client``'s camera at the current environment (the camera preset)."""
        position, look_at = CAMERAS[self.session.config.env]
        with client.atomic():
            client.camera.position = position
            client.camera.look_at = look_at

    def _run(self) -> None:
        clock, last = 0.0, time.monotonic()
        next_tick = last
        shown: ReplayPair | None = None
        while not self._stop.wait(max(0.0, next_tick - time.monotonic())):
            now = time.monotonic()
            # A fixed schedule, so wake-up delays do not add up; after a long stall, start afresh.
            next_tick = max(next_tick + 1.0 / FPS, now)
            clock, last = clock + (now - last) * self.speed, now
            pair = self._current_pair()
            key = _replay_key(pair.solid)
            if self._drawing is None or self._drawing.key != key:
                self._rebuild(key)
                shown = None
            if self.speed == 0 and pair is shown:
                continue
            with self.server.atomic():
                self._drawing.draw(pair, clock, labels_changed=pair is not shown)
            shown = pair
            self.updates_sent += 1
        if self._drawing is not None:
            self._drawing.remove()

    def _current_pair(self) -> ReplayPair:
        """The latest rollouts if they show the chosen environment, else that environment at rest."""
        config = self.session.config
        pair = self.replays.latest()
        if pair is not None and _replay_key(pair.solid) == _config_key(config):
            return pair
        if self._at_rest is None or _replay_key(self._at_rest.solid) != _config_key(config):
            self._at_rest = at_rest(config)
        return self._at_rest

    def _rebuild(self, key: tuple[str, str | None]) -> None:
        if self._drawing is not None:
            self._drawing.remove()
        scene = self.server.scene
        self._drawing = PendulumDrawing(scene) if key[0] == "pendulum" else MassSpringDrawing(scene, key[1])
        position, look_at = CAMERAS[key[0]]
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.position = position
                client.camera.look_at = look_at


def _config_key(config: TrainConfig) -> tuple[str, str | None]:
    return ("pendulum", None) if config.env == "pendulum" else ("mass-spring", config.robot)


def _replay_key(replay: Replay) -> tuple[str, str | None]:
    return ("pendulum", None) if replay.env == "pendulum" else ("mass-spring", replay.robot)
