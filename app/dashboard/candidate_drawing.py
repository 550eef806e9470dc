"""The perturbed policies of one Guided-ES (or Vanilla-ES) iteration as faint ghosts in the 3D scene.

After Step, the replay worker rolls out the 2P candidates θ ± ε_i that the iteration evaluated; they are
drawn as thin lines at the solid model's place (the pendulum's rods, the robot's springs). Of each
antithetic pair θ+ε_i, θ−ε_i the cheaper one is green and the dearer red: the estimate
g ∝ Σ ε_i [f(θ+ε_i) − f(θ−ε_i)] moves the centroid toward the green side. (CMA-ES's samples are not
paired: its better half, the ones it recombines, is green.) The tries are around the centroid *before*
the step; the solid model shows the one after it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from app.dashboard.rollouts import Replay, ReplayPair

CHEAPER, DEARER = np.array([40, 160, 70]), np.array([215, 60, 50])
BACKGROUND = np.array([245, 245, 245])  # the scene's: faded colours blend toward it (every drawing's)
FADE = 0.2  # of the way to the background: faint beside the solid model, still readable
THICKNESS = 0.006

# (replay, step) -> (segments, 2, 3): where one candidate's lines are at that step.
Segments = Callable[[Replay, int], np.ndarray]


def cheaper_side(costs: np.ndarray, antithetic: bool) -> np.ndarray:
    """Which candidates are green: the cheaper of each pair (i, i + P), or the cheaper half unpaired."""
    costs = np.asarray(costs, dtype=np.float64)
    if antithetic and len(costs) % 2 == 0:
        plus, minus = np.split(costs, 2)
        return np.concatenate([plus < minus, minus < plus])
    return costs < np.median(costs)


def candidate_colors(pair: ReplayPair) -> np.ndarray:
    """(len(candidates), 3) faint colours: green on the cheaper side, red on the dearer."""
    costs = [replay.cost for replay in pair.candidates]
    colors = np.where(cheaper_side(costs, pair.antithetic)[:, None], CHEAPER, DEARER)
    return (colors + (BACKGROUND - colors) * FADE).astype(np.uint8)


def candidates_caption(pair: ReplayPair) -> str:
    """What the thin lines are and what their colours say; "" when none are drawn."""
    count = len(pair.candidates)
    if not count:
        return ""
    if pair.antithetic:
        return f"thin: this step's {count} tries θ ± ε · green: the cheaper of each ± pair"
    return f"thin: this step's {count} samples · green: the cheaper half"


class CandidateGhosts:
    """One line-segments node holding every candidate's lines, rebuilt when the candidates change."""

    def __init__(self, scene: viser.SceneApi, name: str, segments: Segments):
        self.scene, self.name, self.segments = scene, name, segments
        self.node: viser.LineSegmentsHandle | None = None
        self._drawn: tuple[Replay, ...] = ()

    def draw(self, pair: ReplayPair, frame: int) -> None:
        """Show ``pair``'s candidates at ``frame`` (of the solid's clock); remove them when it has none."""
        if pair.candidates is not self._drawn:
            self._rebuild(pair)
        if self.node is not None:
            self.node.points = self._points(pair.candidates, frame)

    def _rebuild(self, pair: ReplayPair) -> None:
        if self.node is not None:
            self.node.remove()
            self.node = None
        self._drawn = pair.candidates
        if not pair.candidates:
            return
        per_candidate = len(self.segments(pair.candidates[0], 0))
        colors = np.repeat(candidate_colors(pair), per_candidate, axis=0)
        self.node = self.scene.add_line_segments(
            self.name,
            self._points(pair.candidates, 0),
            np.repeat(colors[:, None], 2, axis=1),
            thickness=THICKNESS,
        )

    def _points(self, candidates: tuple[Replay, ...], frame: int) -> np.ndarray:
        return np.concatenate([self.segments(replay, frame % replay.steps) for replay in candidates])
