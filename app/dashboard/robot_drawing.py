"""The mass-spring robots in the 3D scene: masses, springs coloured by actuation, a floor with distance marks,
the goal, and the ghost lane (after Step, the iteration's perturbed policies as faint springs in a lane of
their own, ``candidate_drawing``); one robot followed by the camera, or a race's robots in three lanes.

Following moves the world, not the camera: the robot's (smoothed) centre is drawn at ``ANCHOR_X`` and the
floor, its marks and the goal slide past, so each browser's camera stays where its user put it and
"Frame camera" always finds the robot. z is up; the robots' 2D plane (x, y) is drawn as (x, 0, y).
"""

from __future__ import annotations

import math

import numpy as np
import viser

from app.dashboard.camera import side_view
from app.dashboard.candidate_drawing import BACKGROUND, CandidateGhosts, candidates_caption
from app.dashboard.meshes import icosphere
from app.dashboard.rollouts import LegReplay, Replay, ReplayPair
from sims.robots import GOAL, GROUND_HEIGHT, get_robot

EXTENDING, CONTRACTING, PASSIVE = np.array([220, 40, 40]), np.array([40, 90, 230]), np.array([150, 150, 150])
MASS_RADIUS = 0.009
GHOST_LANE = 0.22  # the ghost walks in a lane of its own behind the solid robot
CANDIDATE_LANE = 0.11  # after Step, the iteration's perturbed policies walk between the two
RACE_LANE = 0.25  # distance between the race's lanes
ANCHOR_X = 0.0  # where the followed robot's centre is drawn
ROBOT_FRACTION = 0.3  # of the view's width: "about a third" (0.25 at least)
SCREEN_X = -0.4  # the visible canvas's centre: the control panel floats over its right third
FLOOR_RANGE = (-0.3, 1.6)  # x extent of the floor, m
MARK_STEP = 0.1  # a distance mark every 10 cm, labelled
FLOOR_COLOR, MARK_COLOR = (222, 214, 196), (120, 110, 95)
GOAL_COLOR = (30, 160, 60)
MASS_COLOR = (60, 60, 70)


def spring_colors(stretch: np.ndarray, faded: bool) -> np.ndarray:
    """(n_springs, 2, 3) colours: red extending, blue contracting, grey passive; ``faded`` for the ghost."""
    stretch = stretch[:, None]
    colors = np.where(
        stretch > 0, PASSIVE + (EXTENDING - PASSIVE) * stretch, PASSIVE + (PASSIVE - CONTRACTING) * stretch
    )
    if faded:
        colors = colors + (BACKGROUND - colors) * 0.55
    return np.repeat(colors.astype(np.uint8)[:, None], 2, axis=1)


def _springs(points_3d: np.ndarray, anchors) -> np.ndarray:
    """(n_springs, 2, 3): each spring's two ends."""
    return np.stack([points_3d[anchors[0]], points_3d[anchors[1]]], axis=1)


def to_3d(points: np.ndarray, depth: float = 0.0) -> np.ndarray:
    return np.stack([points[:, 0], np.full(len(points), depth), points[:, 1]], axis=-1)


class Lane:
    """One robot drawn at ``depth``: its masses and springs (and a caption)."""

    def __init__(self, scene: viser.SceneApi, name: str, robot_name: str, depth: float, **style):
        robot = get_robot(robot_name)
        self.anchors, self.depth = robot.anchors, depth
        self.faded = style.get("opacity") is not None
        self.group = scene.add_frame(name, show_axes=False)
        rest = to_3d(np.asarray(robot.points), depth)
        vertices, faces = icosphere(MASS_RADIUS)
        self.masses = scene.add_batched_meshes_simple(
            f"{name}/masses",
            vertices,
            faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (robot.n_points, 1)),
            batched_positions=rest,
            batched_colors=style.get("mass_color", MASS_COLOR),
            opacity=style.get("opacity"),
        )
        self.springs = scene.add_line_segments(
            f"{name}/springs", _springs(rest, self.anchors), PASSIVE, thickness=0.007
        )

    def draw(self, replay: Replay | None, frame: int) -> np.ndarray | None:
        """Show ``replay`` at ``frame``; the points drawn, in the lane's frame (None when hidden)."""
        self.group.visible = replay is not None
        if replay is None:
            return None
        step = frame % replay.steps
        points = to_3d(replay.points[step], self.depth)
        self.masses.batched_positions = points
        self.springs.points = _springs(points, self.anchors)
        self.springs.colors = spring_colors(replay.stretch[step], self.faded)
        return points


def add_floor(scene: viser.SceneApi, name: str, depths: tuple[float, float]) -> None:
    """A floor between ``depths`` (y) with a mark across it every 10 cm, labelled along its front edge."""
    near, far = depths[0] - 0.1, depths[1] + 0.1
    low, high = FLOOR_RANGE
    scene.add_box(
        f"{name}/floor",
        FLOOR_COLOR,
        (high - low, far - near, 0.01),
        position=((low + high) / 2, (near + far) / 2, GROUND_HEIGHT - 0.005),
    )
    marks = np.arange(0.0, high + 1e-9, MARK_STEP)
    segments = np.array(
        [[[x, near, GROUND_HEIGHT + 0.0005], [x, far, GROUND_HEIGHT + 0.0005]] for x in marks]
    )
    scene.add_line_segments(f"{name}/marks", segments, MARK_COLOR, thickness=0.0015)
    for x in marks:
        scene.add_label(
            f"{name}/mark_{round(x * 100)}",
            f"{x:.1f} m",
            position=(x, near, GROUND_HEIGHT),
            anchor="top-center",
            font_screen_scale=0.85,
        )


def add_goal(scene: viser.SceneApi, name: str, depth: float) -> None:
    x, height = GOAL
    scene.add_icosphere(f"{name}/goal", 0.012, GOAL_COLOR, position=(x, depth, height))
    pole = np.array([[[x, depth, GROUND_HEIGHT], [x, depth, height]]])
    scene.add_line_segments(f"{name}/goal_pole", pole, GOAL_COLOR, thickness=0.003)
    scene.add_label(
        f"{name}/goal_label",
        f"goal (x = {x:g} m)",
        position=(x, depth, height + 0.02),
        anchor="bottom-center",
    )


class RobotDrawing:
    """One robot followed by the camera, and the ghost of the overlay in the lane behind it."""

    def __init__(self, scene: viser.SceneApi, robot_name: str):
        self.key = ("mass-spring", robot_name, 1)
        self.root = scene.add_frame("/robot", show_axes=False)
        self.world = scene.add_frame("/robot/world", show_axes=False)
        add_floor(scene, "/robot/world", (0.0, GHOST_LANE))
        add_goal(scene, "/robot/world", 0.0)
        self.solid = Lane(scene, "/robot/world/solid", robot_name, 0.0)
        self.ghost = Lane(scene, "/robot/world/ghost", robot_name, GHOST_LANE, opacity=0.35)
        # Captions stay put on screen, above the followed robot (outside the sliding world).
        self.captions = {
            role: scene.add_label(
                f"/robot/{role}_caption", "", position=(ANCHOR_X - 0.11, depth, height), anchor="bottom-left"
            )
            for role, depth, height in (
                ("solid", 0.0, 0.36),
                ("ghost", GHOST_LANE, 0.42),
                ("candidates", CANDIDATE_LANE, 0.39),
            )
        }
        anchors = get_robot(robot_name).anchors
        self.candidates = CandidateGhosts(
            scene,
            "/robot/world/candidates",
            lambda replay, step: _springs(to_3d(replay.points[step], CANDIDATE_LANE), anchors),
        )
        # The goal lies beyond the view for most of an episode: this says how far, at the view's right.
        self.goal_ahead = scene.add_label(
            "/robot/goal_ahead", "", position=(ANCHOR_X + 0.14, 0.0, 0.3), anchor="bottom-right"
        )
        self._goal_text = ""
        points = np.asarray(get_robot(robot_name).points)
        height = float(np.ptp(points[:, 1]))
        centre = (ANCHOR_X, 0.0, GROUND_HEIGHT + height / 2 + 0.02)
        self.camera = side_view(
            centre, float(np.ptp(points[:, 0])), fraction=ROBOT_FRACTION, screen_x=SCREEN_X
        )
        self.drawn_points: np.ndarray | None = None  # the solid robot's masses as last drawn, in the world

    def draw(self, pair: ReplayPair, clock: float, labels_changed: bool) -> None:
        frame = int(clock / pair.solid.dt) % pair.solid.steps
        shift = ANCHOR_X - float(pair.solid.follow[frame])
        # The world (floor, marks, goal, both lanes) slides so that the solid robot stays at ANCHOR_X.
        self.world.position = (shift, 0.0, 0.0)
        points = self.solid.draw(pair.solid, frame)
        self.drawn_points = points + np.array([shift, 0.0, 0.0])
        self.ghost.draw(pair.ghost, frame)
        self.candidates.draw(pair, frame)
        ahead = GOAL[0] - float(pair.solid.follow[frame])
        text = f"goal (x = {GOAL[0]:g} m) {ahead:.1f} m ahead →" if ahead > 0.2 else ""
        if text != self._goal_text:
            self.goal_ahead.text = self._goal_text = text
        if labels_changed:
            self.captions["solid"].text = caption(pair.solid, "solid")
            self.captions["ghost"].text = caption(pair.ghost, "ghost") if pair.ghost is not None else ""
            self.captions["candidates"].text = candidates_caption(pair)

    def remove(self) -> None:
        self.root.remove()


class RaceRobots:
    """The race's robots, one lane each, labelled and coloured by method; the camera frames the track."""

    def __init__(self, scene: viser.SceneApi, robot_name: str, legs: tuple[LegReplay, ...], colors: dict):
        self.key = ("mass-spring", robot_name, len(legs))
        self.root = scene.add_frame("/race", show_axes=False)
        depths = tuple(index * RACE_LANE for index in range(len(legs)))
        add_floor(scene, "/race", (depths[0], depths[-1]))
        add_goal(scene, "/race", depths[-1])
        self.lanes, self.captions = [], []
        for index, leg in enumerate(legs):
            color = colors[leg.algo]
            lane = Lane(scene, f"/race/lane{index}", robot_name, depths[index], mass_color=color)
            scene.add_box(
                f"/race/flag{index}", color, (0.03, 0.03, 0.06), position=(-0.05, depths[index], 0.13)
            )
            self.captions.append(
                scene.add_label(
                    f"/race/caption{index}", "", position=(-0.07, depths[index], 0.17), anchor="bottom-right"
                )
            )
            self.lanes.append(lane)
        middle = (0.45, depths[-1] / 2, GROUND_HEIGHT + 0.08)
        self.camera = side_view(
            middle, 1.0, fraction=0.62, screen_x=SCREEN_X + 0.1, elevation=math.radians(32)
        )
        self.drawn_points = None

    def draw(self, legs: tuple[LegReplay, ...], clock: float, labels_changed: bool) -> None:
        for lane, label, leg in zip(self.lanes, self.captions, legs, strict=True):
            lane.draw(leg.replay, int(clock / leg.replay.dt))
            if labels_changed:
                label.text = leg_caption(leg)

    def remove(self) -> None:
        self.root.remove()


def caption(replay: Replay, role: str) -> str:
    if math.isnan(replay.cost):
        return f"{role}: {replay.source}"
    return f"{role}: {replay.source} · cost {replay.cost:.4g}"


def leg_caption(leg: LegReplay) -> str:
    """A race leg's caption: its method and cost (the legend names the model they all run on)."""
    cost = "–" if math.isnan(leg.replay.cost) else f"{leg.replay.cost:.3g}"
    return f"{leg.label} · cost {cost}"
