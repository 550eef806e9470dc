"""The pendulum rig in the 3D scene: base, motor, rod and bob at the rig's dimensions, the tip's fading trail,
the energy target, an energy gauge, and the motor's torque as an arrow; after Step, the iteration's perturbed
policies as faint rods (``candidate_drawing``); or the race's three pendulums.

The gauge is drawn where the energy puts it: its top is the height the bob would reach at rest with the
energy it has now (h = l·E / (m·g·l_com), measured from the pivot, E = 0 at rest at the horizontal), so
it touches the green target line exactly when the energy error is zero. The torque arrow is an arc
around the hub whose length is the motor command (full circle segment = 1 A, a third of gravity's
largest torque) and whose head points the way it turns the rod.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from app.dashboard.camera import side_view
from app.dashboard.candidate_drawing import BACKGROUND, CandidateGhosts, candidates_caption
from app.dashboard.robot_drawing import caption, leg_caption
from app.dashboard.rollouts import LegReplay, Replay, ReplayPair
from sims.pendulum_model import DEFAULT_MODEL, energy

PIVOT_HEIGHT = 0.45
# The identified rig is a uniform rod: its centre of mass (0.155 m) lies at half its length.
ROD_LENGTH = 2 * DEFAULT_MODEL.com_distance
REACH = ROD_LENGTH + 0.06
TRAIL_STEPS = 40  # 0.4 s of the tip's path at the pendulum's 10 ms step
# (Resent with every scene update, it is most of a viewer's bytes; a point every 2 steps halved them, but
# in Chromium's software renderer the trail then lagged the bob in more frames, so every step is kept.)
GHOST_DEPTH = 0.09  # the ghost swings this far behind the solid one, over the same pivot
CANDIDATE_DEPTH = 0.045  # the step's perturbed policies swing between the two
TRAIL_COLOR = np.array([240, 120, 20])
TARGET_COLOR = (30, 160, 60)
TORQUE_COLOR = (235, 130, 0)
GAUGE_X = -REACH - 0.05
ARROW_RADIUS = 0.06
ARROW_SPAN = math.radians(150)  # the arc's length at full command
ARC_SEGMENTS = 16
RACE_SPACING = 0.7


def _about_y(angle: float) -> np.ndarray:
    """wxyz of a rotation by ``angle`` about +y."""
    return np.array([math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0])


def candidate_rod(replay: Replay, step: int) -> np.ndarray:
    """(1, 2, 3): a perturbed policy's rod at ``step``, pivot to tip, between the solid and the ghost."""
    q = float(replay.angles[step])
    pivot = np.array([0.0, CANDIDATE_DEPTH, PIVOT_HEIGHT])
    tip = pivot + ROD_LENGTH * np.array([np.cos(q), 0.0, np.sin(q)])
    return np.stack([pivot, tip])[None]


def bob_height(q: float, dq: float) -> float:
    """The height above the pivot at which the bob would rest with the energy it has at (q, dq)."""
    return ROD_LENGTH * float(energy(q, dq)) / DEFAULT_MODEL.gravity_torque


def torque_arrow(command: float, offset_x: float = 0.0) -> np.ndarray:
    """(ARC_SEGMENTS + 2, 2, 3) segments: an arc around the hub, ``command`` × ``ARROW_SPAN`` long and
    counter-clockwise in the swing plane for a positive command, with a two-stroke head at its end."""
    span = float(np.clip(command, -1.0, 1.0)) * ARROW_SPAN
    angles = math.pi / 2 + np.linspace(0.0, span, ARC_SEGMENTS + 1)
    arc = np.stack(
        [
            offset_x + ARROW_RADIUS * np.cos(angles),
            np.full_like(angles, -0.04),
            PIVOT_HEIGHT + ARROW_RADIUS * np.sin(angles),
        ],
        axis=-1,
    )
    segments = np.stack([arc[:-1], arc[1:]], axis=1)
    end, direction = arc[-1], arc[-1] - arc[-2]
    length = np.linalg.norm(direction)
    heads = []
    for turn in (0.5, -0.5):
        if length == 0:
            heads.append(np.stack([end, end]))
            continue
        back = -direction / length * 0.018
        rotated = np.array(
            [
                back[0] * math.cos(turn) - back[2] * math.sin(turn),
                0.0,
                back[0] * math.sin(turn) + back[2] * math.cos(turn),
            ]
        )
        heads.append(np.stack([end, end + rotated]))
    return np.concatenate([segments, np.stack(heads)], axis=0)


class Rig:
    """One pendulum apparatus at ``offset_x``: base, post, motor, the arm, its caption."""

    def __init__(self, scene: viser.SceneApi, name: str, offset_x: float, color: tuple, *, ghost: bool):
        self.offset_x = offset_x
        scene.add_box(f"{name}/base", (70, 70, 80), (0.22, 0.16, 0.02), position=(offset_x, 0, 0.01))
        scene.add_box(
            f"{name}/post",
            (90, 90, 100),
            (0.03, 0.03, PIVOT_HEIGHT),
            position=(offset_x, 0.07, PIVOT_HEIGHT / 2),
        )
        scene.add_cylinder(
            f"{name}/motor",
            0.028,
            0.06,
            (40, 40, 45),
            wxyz=(math.sqrt(0.5), math.sqrt(0.5), 0, 0),
            position=(offset_x, 0.035, PIVOT_HEIGHT),
        )
        self.arm = self._arm(scene, f"{name}/solid", 0.0, color, None)
        self.ghost = self._arm(scene, f"{name}/ghost", GHOST_DEPTH, (80, 110, 200), 0.35) if ghost else None
        self.torque = scene.add_line_segments(
            f"{name}/torque", torque_arrow(0.0, offset_x), TORQUE_COLOR, thickness=0.006
        )

    def _arm(
        self, scene: viser.SceneApi, name: str, depth: float, color: tuple, opacity
    ) -> viser.FrameHandle:
        arm = scene.add_frame(name, show_axes=False, position=(self.offset_x, depth, PIVOT_HEIGHT))
        scene.add_box(
            f"{name}/rod", color, (ROD_LENGTH, 0.012, 0.012), position=(ROD_LENGTH / 2, 0, 0), opacity=opacity
        )
        scene.add_icosphere(f"{name}/bob", 0.022, color, position=(ROD_LENGTH, 0, 0), opacity=opacity)
        scene.add_icosphere(f"{name}/hub", 0.014, (60, 60, 60), opacity=opacity)
        return arm

    def draw(self, replay: Replay, frame: int) -> int:
        """Pose the arm and the torque arrow at ``frame``; the frame drawn."""
        step = frame % replay.steps
        # q is measured from the horizontal, counter-clockwise in the swing plane (x, z): a rotation
        # about +y turns x toward -z, hence the minus sign.
        self.arm.wxyz = _about_y(-float(replay.angles[step]))
        self.torque.points = torque_arrow(float(replay.command[step]), self.offset_x)
        return step


def add_target(scene: viser.SceneApi, name: str, low_x: float, high_x: float) -> None:
    line = np.array([[[low_x, 0.0, PIVOT_HEIGHT], [high_x, 0.0, PIVOT_HEIGHT]]])
    scene.add_line_segments(name, line, TARGET_COLOR, thickness=0.003)
    scene.add_label(
        f"{name}/label",
        "target energy: at rest, horizontal",
        position=(low_x, 0, PIVOT_HEIGHT + 0.012),
        anchor="bottom-left",
    )


class PendulumDrawing:
    """The rig, its energy gauge and trail, and the ghost of the overlay."""

    def __init__(self, scene: viser.SceneApi):
        self.key = ("pendulum", None, 1)
        self.root = scene.add_frame("/pendulum", show_axes=False)
        add_target(scene, "/pendulum/target", GAUGE_X - 0.03, REACH)
        self.rig = Rig(scene, "/pendulum/rig", 0.0, (200, 60, 30), ghost=True)
        bottom = PIVOT_HEIGHT - ROD_LENGTH
        frame = np.array([[[GAUGE_X, 0.0, bottom], [GAUGE_X, 0.0, PIVOT_HEIGHT + 0.1]]])
        scene.add_line_segments("/pendulum/gauge_frame", frame, (200, 200, 200), thickness=0.012)
        self.gauge = scene.add_line_segments(
            "/pendulum/gauge", frame + np.array([0.0, -0.01, 0.0]), TORQUE_COLOR, thickness=0.012
        )
        scene.add_label(
            "/pendulum/gauge_label", "energy", position=(GAUGE_X, 0, bottom - 0.01), anchor="top-center"
        )
        self.captions = {
            role: scene.add_label(
                f"/pendulum/{role}_caption", "", position=(-REACH, 0, bottom - height), anchor="top-left"
            )
            for role, height in (("solid", 0.05), ("ghost", 0.09), ("candidates", 0.13))
        }
        self.candidates = CandidateGhosts(scene, "/pendulum/candidates", candidate_rod)
        segments = np.zeros((TRAIL_STEPS - 1, 2, 3))
        self.trail = scene.add_line_segments("/pendulum/trail", segments, TRAIL_COLOR, thickness=0.005)
        self.camera = side_view(
            (0.0, 0.0, PIVOT_HEIGHT - 0.05),
            2 * REACH + 0.12,
            fraction=0.6,
            screen_x=-0.35,
            elevation=math.radians(6),
        )

    def draw(self, pair: ReplayPair, clock: float, labels_changed: bool) -> None:
        solid = pair.solid
        frame = self.rig.draw(solid, int(clock / solid.dt))
        bottom = PIVOT_HEIGHT - ROD_LENGTH
        top = PIVOT_HEIGHT + bob_height(float(solid.angles[frame]), float(solid.velocities[frame]))
        self.gauge.points = np.array([[[GAUGE_X, -0.01, bottom], [GAUGE_X, -0.01, max(bottom, top)]]])
        self._draw_trail(solid.angles, frame)
        self.candidates.draw(pair, frame)
        self.rig.ghost.visible = pair.ghost is not None
        if pair.ghost is not None:
            self.rig.ghost.wxyz = _about_y(-float(pair.ghost.angles[frame % pair.ghost.steps]))
        if labels_changed:
            self.captions["solid"].text = caption(solid, "solid")
            self.captions["ghost"].text = caption(pair.ghost, "ghost") if pair.ghost is not None else ""
            self.captions["candidates"].text = candidates_caption(pair)

    def _draw_trail(self, angles: np.ndarray, frame: int) -> None:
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

    def remove(self) -> None:
        self.root.remove()


class RacePendulums:
    """The race's pendulums side by side, each rod in its method's colour, with a caption under it."""

    def __init__(self, scene: viser.SceneApi, legs: tuple[LegReplay, ...], colors: dict):
        self.key = ("pendulum", None, len(legs))
        self.root = scene.add_frame("/race", show_axes=False)
        offsets = [(index - (len(legs) - 1) / 2) * RACE_SPACING for index in range(len(legs))]
        add_target(scene, "/race/target", offsets[0] - REACH, offsets[-1] + REACH)
        self.rigs = [
            Rig(scene, f"/race/rig{i}", x, colors[leg.algo], ghost=False)
            for i, (x, leg) in enumerate(zip(offsets, legs, strict=True))
        ]
        bottom = 0.0
        self.captions = [
            scene.add_label(f"/race/caption{i}", "", position=(x, 0, bottom), anchor="top-center")
            for i, x in enumerate(offsets)
        ]
        width = offsets[-1] - offsets[0] + 2 * REACH
        self.camera = side_view(
            (0.0, 0.0, PIVOT_HEIGHT - 0.08), width, fraction=0.55, screen_x=-0.41, elevation=math.radians(6)
        )

    def draw(self, legs: tuple[LegReplay, ...], clock: float, labels_changed: bool) -> None:
        for rig, label, leg in zip(self.rigs, self.captions, legs, strict=True):
            rig.draw(leg.replay, int(clock / leg.replay.dt))
            if labels_changed:
                label.text = leg_caption(leg)

    def remove(self) -> None:
        self.root.remove()
