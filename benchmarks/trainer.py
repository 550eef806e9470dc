"""``ges-drs bench trainer``: Guided-ES iterations/s on the DRS, and what the trainer's bookkeeping costs
(``--preset dashboard``: the dashboard's default iteration instead, ``benchmarks/trainer_dashboard.py``).

For the pendulum and robotB (evaluation on the DRS, P = 20, shooting surrogate with T_sim = 10), three
loops run the same iterations: the bare ask/evaluate/tell loop written out here, the trainer without a
run directory, and the trainer writing ``log.jsonl`` and ``checkpoint.npz`` every iteration. The
overhead is the last against the first, measured in the same process after compilation.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from app.errors import ConfigError, flag
from benchmarks.timing import markdown_table


@dataclass
class TrainerBenchmark:
    """Guided-ES iterations/s on the DRS and the trainer's logging/checkpointing overhead."""

    iterations: int = 5
    """Timed iterations per loop and round (after a warm-up of 3); short, so that the three loops of a
    round meet the machine at the same speed (this VM's speed drifts by ±10 % within seconds)."""
    pairs: int = 20
    """P antithetic pairs."""
    sim_steps: int = 10
    """T_sim of the shooting surrogate."""
    rounds: int | None = None
    """Each loop is timed this many times, alternating; the median round is reported (default: 24 on
    the DRS, 3 for the dashboard preset, whose iterations are ten times longer)."""
    preset: Literal["drs", "dashboard"] = "drs"
    """drs: the loops above on the DRS; dashboard: the dashboard's default iteration phase by phase,
    against the path of before issue 14 (benchmarks/trainer_dashboard.py; --iterations 10 is plenty)."""

    def __post_init__(self) -> None:
        if self.rounds is None:
            self.rounds = 24 if self.preset == "drs" else 3
        for name in ("iterations", "pairs", "sim_steps", "rounds"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{flag(name)} must be >= 1, got {getattr(self, name)}")


def _bare_loop(trainer, iterations: int) -> float:
    """The iteration without the trainer: surrogate, ask, evaluate centroid and candidates, tell."""
    import jax.numpy as jnp
    import numpy as np

    from app.trainer import surrogate_builder

    config, strategy, backend = trainer.config, trainer.strategy, trainer.backend
    build = surrogate_builder(
        trainer.task, config.toi, config.surrogate_hyper(trainer.param_groups), trainer.gradient
    )
    state = trainer.state
    started = time.perf_counter()
    for _ in range(iterations):
        surrogate = build(state.mean)
        candidates, state = strategy.ask(state, surrogate)
        costs = backend.evaluate(np.asarray(jnp.concatenate([state.mean[None], candidates]))).costs
        state = strategy.tell(state, candidates, jnp.asarray(costs[1:]))
    state.mean.block_until_ready()
    return time.perf_counter() - started


def _trainer_loop(trainer, iterations: int) -> float:
    started = time.perf_counter()
    for _ in range(iterations):
        trainer.step()
    return time.perf_counter() - started


def run(config: TrainerBenchmark) -> int:
    from app.config import TrainConfig
    from app.trainer import Trainer

    if config.preset == "dashboard":
        from benchmarks.trainer_dashboard import run_dashboard_preset

        return run_dashboard_preset(config.iterations, config.rounds)

    rows = []
    for env in ("pendulum", "mass-spring"):
        train_config = TrainConfig(
            env=env,
            robot="robotB",
            backend="drs",
            pairs=config.pairs,
            surrogate="shooting",
            sim_steps=config.sim_steps,
            iterations=10**9,
        )
        with tempfile.TemporaryDirectory() as folder:
            bare = Trainer(train_config)
            headless = Trainer(train_config)
            logged = Trainer.create(train_config, Path(folder) / "run")
            for trainer in (bare, headless, logged):
                _trainer_loop(trainer, 3)
            times = {"bare": [], "trainer": [], "logged": []}
            for _ in range(config.rounds):
                times["bare"].append(_bare_loop(bare, config.iterations))
                times["trainer"].append(_trainer_loop(headless, config.iterations))
                times["logged"].append(_trainer_loop(logged, config.iterations))
        medians = {name: statistics.median(samples) for name, samples in times.items()}
        label = "pendulum" if env == "pendulum" else "robotB"
        rate = {name: config.iterations / seconds for name, seconds in medians.items()}
        rows.append(
            [
                label,
                f"{rate['bare']:.1f}",
                f"{rate['trainer']:.1f}",
                f"{rate['logged']:.1f}",
                f"{100 * (medians['logged'] / medians['bare'] - 1):+.1f} %",
            ]
        )
    print(
        f"Guided-ES, DRS evaluation, P = {config.pairs}, shooting T_sim = {config.sim_steps}: "
        f"iterations/s, median of {config.rounds} alternating rounds of {config.iterations} iterations each"
    )
    header = ["task", "bare ask/tell loop", "trainer", "trainer + log + checkpoint", "overhead vs bare"]
    print(markdown_table(header, rows))
    return 0


if __name__ == "__main__":
    import tyro

    sys.exit(run(tyro.cli(TrainerBenchmark)))
