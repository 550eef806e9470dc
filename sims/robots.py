"""DiffTaichi's mass-spring robots: their data, constants and controller, without JAX.

NumPy-only so that worker processes of the pymunk reality model can use the same controller as the
differentiable simulator (``sims.mass_spring``) without importing JAX. The controller functions take the
array namespace ``xp`` (``numpy`` or ``jax.numpy``) so that both share one definition of the maths.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from importlib import resources
from types import ModuleType

import numpy as np

DT = 0.004
DEFAULT_STEPS = 682
GRAVITY = -4.8
GROUND_HEIGHT = 0.1
DAMPING = 15.0
SPRING_OMEGA = 10
N_SINE_WAVES = 10
N_HIDDEN = 32
GOAL = (0.9, 0.2)
HEAD_ID = 0
# Below this downward speed a point is treated as resting, as in DiffTaichi's TOI rule.
TOI_SPEED_EPSILON = 1e-4
# Added to a spring's length so that a collapsed spring has a finite direction.
LENGTH_EPSILON = 1e-4
OBSERVATION_SCALE = 0.05
SINE_PHASE_SHIFTS = tuple(2 * math.pi / N_SINE_WAVES * j for j in range(N_SINE_WAVES))


@dataclass(frozen=True)
class Robot:
    """A mass-spring robot: unit point masses at rest and springs between them.

    Stored as tuples so that a robot is hashable and can be a static argument of ``jax.jit``.
    """

    name: str
    points: tuple[tuple[float, float], ...]
    springs: tuple[tuple[int, int, float, float, float], ...]

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def n_springs(self) -> int:
        return len(self.springs)

    @property
    def n_inputs(self) -> int:
        return N_SINE_WAVES + 4 * self.n_points + 2

    @property
    def anchors(self) -> tuple[np.ndarray, np.ndarray]:
        springs = np.asarray(self.springs)
        return springs[:, 0].astype(np.int32), springs[:, 1].astype(np.int32)

    @property
    def rest_length(self) -> np.ndarray:
        return np.asarray(self.springs)[:, 2]

    @property
    def stiffness(self) -> np.ndarray:
        return np.asarray(self.springs)[:, 3]

    @property
    def actuation(self) -> np.ndarray:
        """Relative length change per unit of activation; 0 marks a passive spring."""
        return np.asarray(self.springs)[:, 4]

    @property
    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        return {
            "w1": (N_HIDDEN, self.n_inputs),
            "b1": (N_HIDDEN,),
            "w2": (self.n_springs, N_HIDDEN),
            "b2": (self.n_springs,),
        }


@functools.cache
def _robot_table() -> dict[str, Robot]:
    text = resources.files("sims").joinpath("data/robots.json").read_text()
    table = json.loads(text)
    return {
        name: Robot(
            name=name,
            points=tuple((float(x), float(y)) for x, y in entry["points"]),
            springs=tuple(
                (int(a), int(b), float(rest), float(stiff), float(act))
                for a, b, rest, stiff, act in entry["springs"]
            ),
        )
        for name, entry in sorted(table.items())
        if not name.startswith("_")  # "_columns" documents the file's layout
    }


ROBOT_NAMES: tuple[str, ...] = ("robotA", "robotB", "robotC", "robotD")


def get_robot(robot: str | Robot) -> Robot:
    """Return the robot of that name (``"robotA"`` .. ``"robotD"``), or the robot object itself."""
    if isinstance(robot, Robot):
        return robot
    table = _robot_table()
    if robot not in table:
        raise ValueError(f"unknown robot {robot!r}; valid names: {', '.join(table)}")
    return table[robot]


def validate_params(robot: Robot, params: dict) -> None:
    """Raise ``ValueError`` naming the key and the shapes when ``params`` does not fit ``robot``."""
    if not hasattr(params, "keys"):
        raise ValueError(f"params must be a dict with keys w1, b1, w2, b2, got {type(params).__name__}")
    for key, shape in robot.param_shapes.items():
        if key not in params:
            raise ValueError(f"params is missing {key!r} (expected shape {shape} for {robot.name})")
        given = tuple(np.shape(params[key]))
        if given != shape:
            raise ValueError(f"params[{key!r}] has shape {given}, expected {shape} for {robot.name}")
    extra = set(params.keys()) - set(robot.param_shapes)
    if extra:
        raise ValueError(f"params has unexpected keys {sorted(extra)}; expected w1, b1, w2, b2")


def controller_inputs(robot: Robot, t, x, v, xp: ModuleType = np):
    """The policy's observation at state ``t``: 10 phase-shifted sines of time, each point's offset from
    the centroid and its velocity (scaled by 0.05), and the goal's offset from the centroid.

    ``x`` and ``v`` are (n_points, 2) arrays of namespace ``xp``; the result has ``robot.n_inputs`` entries.
    Constants are rounded to the dtype of ``x`` in the order DiffTaichi does, so float32 results agree.
    """
    dtype = x.dtype
    center = xp.sum(x, axis=0) * xp.asarray(1.0 / robot.n_points, dtype)
    phase = xp.asarray(SPRING_OMEGA * t, dtype) * xp.asarray(DT, dtype)
    sines = xp.sin(phase + xp.asarray(SINE_PHASE_SHIFTS, dtype))
    scale = xp.asarray(OBSERVATION_SCALE, dtype)
    per_point = xp.concatenate([(x - center) * scale, v * scale], axis=1)
    goal_offset = xp.asarray(GOAL, dtype) - center
    return xp.concatenate([sines, xp.reshape(per_point, (-1,)), goal_offset])


def policy(params, inputs, xp: ModuleType = np):
    """Two tanh layers: the activation of every spring, in [-1, 1]."""
    hidden = xp.tanh(params["w1"] @ inputs + params["b1"])
    return xp.tanh(params["w2"] @ hidden + params["b2"])
