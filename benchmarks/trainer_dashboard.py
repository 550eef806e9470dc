"""``ges-drs bench trainer --preset dashboard``: the dashboard's default iteration, phase by phase.

The dashboard starts on the tuned pendulum Guided-ES (``app.dashboard.choices.DASHBOARD_DEFAULTS``: the
reality model, shooting surrogate). Two paths run the same iterations in one process, alternating rounds:

- *before*: the path of before issue 14, kept selectable: autodiff through the DRS rollout for the
  surrogate, every reality episode in-process (``PoolSettings(workers=1)``) through pymunk's public API
  (``ReferencePlant``);
- *now*: the defaults: the simulators' hand-written adjoint, episodes over the usable cores, the rig's
  substeps through chipmunk's functions directly (the same episodes bit for bit).

Each path is timed as a bare loop written out here, phase by phase (DRS surrogate, ask, backend episodes,
tell; each phase blocks until its result is ready), as the trainer without a run directory and as the
trainer writing ``log.jsonl`` and ``checkpoint.npz``; for *now* also as the dashboard's training session
(``TrainingSession`` without a browser), whose extra time over the trainer is what publishing costs. The
Guided-ES basis change (thin QR instead of a wide SVD) is in both paths: its gain is not in the ratio.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.timing import markdown_table

PHASES = ("surrogate", "ask", "episodes", "tell")


def _paths() -> dict[str, dict]:
    """Per path: the trainer's arguments and the reality model's plant (None: the one the trainer builds)."""
    from sims.reality.pendulum_plant import ReferencePlant
    from sims.reality.pools import PoolSettings

    return {
        "before (autodiff, episodes in-process)": {
            "trainer": {"gradient": "autodiff", "pool": PoolSettings(workers=1)},
            "plant": ReferencePlant,
        },
        "now (adjoint, episodes over the cores)": {
            "trainer": {"gradient": "adjoint", "pool": None},
            "plant": None,
        },
    }


def _with_plant(trainer, plant: type | None, pool) -> object:
    """``trainer`` evaluating on a reality pendulum of its settings built with ``plant`` (None: as it is)."""
    from app.backends import RealityBackend
    from sims.reality.pendulum import RealityPendulum

    if plant is None:
        return trainer
    config = trainer.config
    model = RealityPendulum(gap=config.gap, seed=config.seed, pool=pool, plant=plant)
    trainer.switch_backend(RealityBackend("reality", model), config)
    return trainer


def _phase_loop(trainer, iterations: int) -> dict[str, float]:
    """Seconds per iteration in each phase of ``Trainer.step``, written out; the trainer's state is kept."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from app.trainer import surrogate_builder

    config, strategy, backend = trainer.config, trainer.strategy, trainer.backend
    hyper = config.surrogate_hyper(trainer.param_groups)
    build = surrogate_builder(trainer.task, config.toi, hyper, trainer.gradient)
    state, seconds = trainer.state, dict.fromkeys(PHASES, 0.0)
    for _ in range(iterations):
        marks = [time.perf_counter()]
        surrogate = jax.block_until_ready(build(state.mean))
        marks.append(time.perf_counter())
        candidates, asked = jax.block_until_ready(strategy.ask(state, surrogate))
        marks.append(time.perf_counter())
        costs = backend.evaluate(np.asarray(jnp.concatenate([state.mean[None], candidates]))).costs
        marks.append(time.perf_counter())
        state = jax.block_until_ready(strategy.tell(asked, candidates, jnp.asarray(costs[1:])))
        marks.append(time.perf_counter())
        for phase, start, end in zip(PHASES, marks[:-1], marks[1:], strict=True):
            seconds[phase] += end - start
    return {phase: total / iterations for phase, total in seconds.items()}


def _trainer_loop(trainer, iterations: int) -> float:
    started = time.perf_counter()
    for _ in range(iterations):
        trainer.step()
    return (time.perf_counter() - started) / iterations


def _session_seconds(config, runs_dir: Path, iterations: int, warmup: int) -> float:
    """Seconds per iteration of the dashboard's training session, after ``warmup`` iterations."""
    from app.dashboard.session import TrainingSession

    session = TrainingSession(config, runs_dir)
    session.start_thread()
    try:
        session.wait_until(lambda snapshot: snapshot.runs and len(snapshot.runs[-1].costs) >= warmup, 600)
        started = time.perf_counter()
        session.wait_until(lambda snapshot: len(snapshot.runs[-1].costs) >= warmup + iterations, 600)
        return (time.perf_counter() - started) / iterations
    finally:
        session.stop()


def _basis_seconds(k: int, n: int, repeats: int = 20) -> tuple[float, float]:
    """Median seconds of the Guided-ES basis of a (k, n) history: the wide SVD of before, the thin QR now."""
    import jax
    import jax.numpy as jnp

    from optimizers.guided_es import orthonormal_basis

    rows = jax.random.normal(jax.random.key(0), (k, n))
    wide_svd = jax.jit(lambda h: jnp.linalg.svd(h, full_matrices=False))
    thin_qr = jax.jit(orthonormal_basis)
    medians = []
    for fn in (wide_svd, thin_qr):
        jax.block_until_ready(fn(rows))
        samples = []
        for _ in range(repeats):
            started = time.perf_counter()
            jax.block_until_ready(fn(rows))
            samples.append(time.perf_counter() - started)
        medians.append(statistics.median(samples))
    return medians[0], medians[1]


def run_dashboard_preset(iterations: int, rounds: int, warmup: int = 2) -> int:
    from app.dashboard.choices import DASHBOARD_DEFAULTS
    from app.trainer import Trainer

    config = DASHBOARD_DEFAULTS.replace(iterations=10**9)
    per_path: dict[str, dict[str, list[float]]] = {}
    with tempfile.TemporaryDirectory() as folder:
        loops = {}
        for number, (label, path) in enumerate(_paths().items()):
            options, plant = path["trainer"], path["plant"]
            trainers = tuple(
                _with_plant(trainer, plant, options["pool"])
                for trainer in (
                    Trainer(config, **options),
                    Trainer(config, **options),
                    Trainer.create(config, Path(folder) / f"run{number}", **options),
                )
            )
            for trainer in trainers:
                _trainer_loop(trainer, warmup)  # compiles, and fills the Guided-ES history
            loops[label] = trainers
            per_path[label] = {name: [] for name in (*PHASES, "bare", "trainer", "logged")}
        parameters = int(trainers[0].theta.size)  # n, for the basis timing below
        for _ in range(rounds):
            for label, (bare, headless, logged) in loops.items():
                phases = _phase_loop(bare, iterations)
                for phase, seconds in phases.items():
                    per_path[label][phase].append(seconds)
                per_path[label]["bare"].append(sum(phases.values()))
                per_path[label]["trainer"].append(_trainer_loop(headless, iterations))
                per_path[label]["logged"].append(_trainer_loop(logged, iterations))
        for trainers in loops.values():
            for trainer in trainers:
                trainer.close()
        session = _session_seconds(config, Path(folder) / "session", iterations, warmup)
    medians = {
        label: {name: statistics.median(samples) for name, samples in times.items()}
        for label, times in per_path.items()
    }
    _print(config, iterations, rounds, medians, session)
    svd_s, qr_s = _basis_seconds(config.k, parameters)
    print(
        f"the Guided-ES basis of the k = {config.k} history: {1000 * svd_s:.2f} ms by the wide SVD of "
        f"before, {1000 * qr_s:.2f} ms by the thin QR now ({svd_s / qr_s:.0f}x; the QR is in both paths)"
    )
    return 0


def _print(config, iterations: int, rounds: int, medians: dict, session_s: float) -> None:
    print(
        f"The dashboard's default iteration: pendulum Guided-ES on the reality model, P = {config.pairs} "
        f"({2 * config.pairs + 1} episodes), shooting T_sim = {config.sim_steps}; medians of {rounds} x "
        f"{iterations} iterations, ms per iteration"
    )
    header = [
        "path",
        *PHASES,
        "bare loop",
        "trainer",
        "trainer + log + checkpoint",
        "overhead vs bare",
        "iterations/s",
    ]
    rows = []
    for label, m in medians.items():
        rows.append(
            [
                label,
                *(f"{1000 * m[phase]:.1f}" for phase in PHASES),
                f"{1000 * m['bare']:.1f}",
                f"{1000 * m['trainer']:.1f}",
                f"{1000 * m['logged']:.1f}",
                f"{100 * (m['logged'] / m['bare'] - 1):+.1f} %",
                f"{1 / m['logged']:.2f}",
            ]
        )
    print(markdown_table(header, rows))
    before, now = (m["logged"] for m in medians.values())
    print(f"now / before: {before / now:.2f}x the iterations/s (trainer with its run directory)")
    print(
        f"dashboard session (no browser), now: {1000 * session_s:.1f} ms per iteration, {1 / session_s:.2f} "
        f"iterations/s; publishing and the session's thread: {100 * (session_s / now - 1):+.1f} % over the "
        "trainer with its run directory"
    )
