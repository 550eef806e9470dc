"""Lesson mode: the sentence that states each environment's task and what its cost means, and the scripted
class sequence of docs/lesson.md, which the page's "Next in the lesson" applies one step at a time.

Browser-free: a step is data (which environment and algorithm at their tuned settings, what to change on
top, whether to draw the ghost, whether to race) and ``apply_step`` runs it against a ``TrainingSession``
through the same calls as the controls. The lesson's progress is one ``LessonProgress`` per dashboard,
shared by every page, so the students see which step the class is at.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from app.config import TrainConfig
from app.dashboard.choices import tuned_changes
from app.dashboard.session import TrainingSession
from app.presets import MASS_SPRING_PRESETS, PENDULUM_GUIDED

PENDULUM_TASK = (
    "**Task** · swing the pendulum up to the green line, with a motor a third as strong as gravity "
    "(0.065 against 0.19 N·m): the policy must pump energy in, swing by swing. "
    "**Cost** = Σₜ (Eₜ − E_target)², the energy error squared and summed over the 5 s episode: 18 hanging "
    "still, about 2 at best."
)
ROBOT_TASK = (
    "**Task** · {robot} must walk right (+x) in 2.7 s by contracting (blue) and extending (red) its "
    "springs. **Cost** = −x of its head at the end, in metres: negative is good, −0.4 means the head "
    "ended 0.4 m right of the origin (it starts near 0.2)."
)


def task_sentence(config: TrainConfig) -> str:
    """What the environment's robot must do and what its cost means, in one sentence (markdown)."""
    if config.env == "pendulum":
        return PENDULUM_TASK
    return ROBOT_TASK.format(robot=config.robot)


@dataclass(frozen=True)
class LessonStep:
    """One step of the class: ``env``/``robot``/``algo`` at their tuned settings plus ``changes``; a new
    run from θ0 (or the race); ``overlay`` draws the other model's ghost."""

    title: str
    watch: str
    env: str = "pendulum"
    robot: str | None = None
    algo: str = "guided"
    changes: dict[str, Any] = field(default_factory=dict)
    overlay: bool = False
    race: bool = False

    def config_changes(self) -> dict[str, Any]:
        return {**tuned_changes(self.env, self.robot, self.algo), **self.changes}


LESSON: tuple[LessonStep, ...] = (
    LessonStep(
        "Plain ES (α = 1)",
        "Every perturbation is a blind guess among 4,801 directions: the cost falls slowly and noisily. "
        "Note the episodes it takes to get below 6.",
        changes={"alpha": 1.0},
    ),
    LessonStep(
        "Guided-ES",
        f"The same, but α = {PENDULUM_GUIDED.alpha:g}: {1 - PENDULUM_GUIDED.alpha:.0%} of the search now "
        "follows the simulator's directions. The new curve falls below 6 in about a hundred episodes; "
        "compare it with plain ES.",
    ),
    LessonStep(
        "Misleading gradients: naive contact",
        "robotB, trained by gradient descent on the simulator alone, with the naive ground contact: its "
        "gradients point the wrong way at impacts, so GD tuned for them takes tiny steps (larger ones "
        "oscillate) and the robot barely learns to walk.",
        env="mass-spring",
        robot="robotB",
        algo="gd",
    ),
    LessonStep(
        "… and with the time-of-impact fix",
        "The same with TOI contact, at its own tuned step: correct gradients, and the robot walks. "
        "Guided-ES, by contrast, learns even from the naive gradients, because real episodes judge every "
        "step (docs/results.md; on robotB a Vanilla-ES tuned as carefully is as fast).",
        env="mass-spring",
        robot="robotB",
        algo="gd",
        changes={
            "toi": True,
            "lr": MASS_SPRING_PRESETS["gd_toi"].lr,
            "optimizer": MASS_SPRING_PRESETS["gd_toi"].optimizer,
        },
    ),
    LessonStep(
        "The sim-to-real gap",
        "The pendulum again, with the reality model made twice as different as the rig (gap 2). The ghost "
        "is the same policy in the simulator: they swing apart. Guided-ES still learns, because the costs "
        "that decide each update are measured on the reality model, not in the simulator.",
        changes={"gap": 2.0},
        overlay=True,
    ),
    LessonStep(
        "The race",
        "Guided-ES, Vanilla-ES and CMA-ES side by side from the same θ0, each at its tuned settings, with "
        "500 episodes each. The card at the end says how many episodes each needed to reach each cost.",
        race=True,
    ),
)


def apply_step(step: LessonStep, session: TrainingSession, set_overlay: Any) -> list[str]:
    """Apply ``step``: its settings as a new run from θ0 (the run before it is left as it was: no live
    change lands on it), the ghost, or the race; the notices of settings that followed (``ConfigError``
    if the settings are refused, and nothing changes)."""
    notices = session.update(new_run=not step.race, **step.config_changes())
    set_overlay(step.overlay)
    if step.race:
        session.race()
    return notices


class LessonProgress:
    """Which step the class is at (0: not begun; ``len(LESSON)``: done), shared by every page."""

    def __init__(self, steps: tuple[LessonStep, ...] = LESSON):
        self.steps = steps
        self._done = 0
        self._lock = threading.Lock()

    @property
    def done(self) -> int:
        with self._lock:
            return self._done

    def next_step(self) -> LessonStep | None:
        """The step to apply next (and count it as applied); None when the lesson is over."""
        with self._lock:
            if self._done >= len(self.steps):
                return None
            self._done += 1
            return self.steps[self._done - 1]

    def restart(self) -> None:
        with self._lock:
            self._done = 0

    def markdown(self) -> str:
        """Where the class is and what to watch."""
        done = self.done
        if done == 0:
            return (
                f"**Lesson** · {len(self.steps)} steps (docs/lesson.md): press **Next in the lesson** to "
                f"begin with *{self.steps[0].title}*."
            )
        step = self.steps[done - 1]
        coming = f" Next: *{self.steps[done].title}*." if done < len(self.steps) else " The lesson is over."
        return f"**Step {done} of {len(self.steps)} · {step.title}** · {step.watch}{coming}"
