"""The tuned training configurations, per environment and method: what ``ges-drs tune`` chose, each
naming the file in ``docs/results/tuning/`` that chose it (or saying it was not tuned). The dashboard
starts from them, its race runs them, and the reproduction's experiments (``app.experiments.protocol``)
are built from them. The mass-spring robots other than robotB take robotB's (``preset``)."""

from __future__ import annotations

from app.config import TrainConfig
from app.errors import ConfigError

# Tuned values are the search's best, rounded to 3 significant digits.
# Tuned under issue 15's protocol (20 configurations x tuning seeds 1001, 1002, 500 episodes; seed 1000
# rejected as saturated): docs/results/tuning/pendulum-guided.json (its c17). sim_lr None: the ES's lr.
PENDULUM_GUIDED = TrainConfig(
    env="pendulum",
    algo="guided",
    backend="reality",
    gap=1.0,
    lr=0.0699,
    pairs=6,
    optimizer="fromage",
    sigma=0.16,
    alpha=0.115,
    surrogate="shooting",
    sim_steps=37,
)
# Tuned under issue 15's protocol (10 configurations x tuning seeds 1000, 1001, 10,000 episodes on the
# naive DRS): docs/results/tuning/mass-spring-guided.json (its c08).
MASS_SPRING_GUIDED = TrainConfig(
    env="mass-spring",
    robot="robotB",
    algo="guided",
    backend="drs",
    toi=False,
    lr=0.0027,
    pairs=8,
    optimizer="fromage",
    sigma=0.634,
    alpha=0.338,
    surrogate="shooting",
    sim_steps=23,
    sim_lr=0.0238,
)

# The sim-only pendulum baseline: GD on the DRS to convergence, 5,000 DRS steps (about 25 s on an idle core
# of this machine). Tuned under issue 15's protocol (20 configurations x seeds 1001, 1002; deployed at
# gap 1: 2.17): docs/results/tuning/pendulum-gd_sim.json.
PENDULUM_GD_SIM = TrainConfig(
    env="pendulum", algo="gd", backend="reality", gap=1.0, lr=0.0012, optimizer="adam", surrogate="gradient"
)
PENDULUM_DRS_STEPS = 5_000

PENDULUM_PRESETS: dict[str, TrainConfig] = {
    "guided": PENDULUM_GUIDED,
    # Tuned under issue 15's protocol (20 configurations x seeds 1001, 1002, 500 episodes):
    # docs/results/tuning/pendulum-guided_adaptive.json (its c17; α starts at 0.544, the search's
    # template, and adapts from probes at probe_sigma 0.01; probe pairs k + 1).
    "guided_adaptive": PENDULUM_GUIDED.replace(
        adaptive_alpha=True, alpha=0.544, pairs=11, k=2, lr=0.00692, sigma=0.703, sim_steps=34
    ),
    # Tuned under issue 15's protocol: docs/results/tuning/pendulum-vanilla.json (its c11).
    "vanilla": TrainConfig(
        env="pendulum",
        algo="vanilla",
        backend="reality",
        gap=1.0,
        lr=0.04,
        pairs=11,
        optimizer="fromage",
        sigma=0.00164,
    ),
    # Tuned under issue 15's protocol: docs/results/tuning/pendulum-cma.json (its c14; 2 of its 20
    # configurations, both P = 1, failed in the search on pycma's mirrored sampling, fixed since). Diagonal
    # covariance: a full one on 4,801 parameters writes a 372 MB checkpoint every iteration, and pycma's
    # full update costs O(n²λ).
    "cma": TrainConfig(
        env="pendulum",
        algo="cma",
        backend="reality",
        gap=1.0,
        sigma=0.00454,
        pairs=4,
        lr=0.691,
        cma_diagonal=True,
    ),
    "gd_sim": PENDULUM_GD_SIM,
    # Guided-ES started from gd_sim's policy (the reproduction's guided_pretrained), at Guided-ES's tuned
    # settings: the protocol's search for it of its own did not finish.
    "guided_pretrained": PENDULUM_GUIDED,
}

MASS_SPRING_PRESETS: dict[str, TrainConfig] = {
    "guided": MASS_SPRING_GUIDED,
    # Tuned under issue 15's protocol, as Guided-ES: docs/results/tuning/mass-spring-guided_adaptive.json
    # (its c05; α starts at 0.997, the search's template, and adapts; probe pairs k + 1).
    "guided_adaptive": MASS_SPRING_GUIDED.replace(
        adaptive_alpha=True,
        alpha=0.997,
        pairs=8,
        k=4,
        lr=0.0289,
        sigma=0.0874,
        sim_steps=31,
        sim_lr=0.975,
    ),
    # Tuned under issue 15's protocol: docs/results/tuning/mass-spring-vanilla.json (its c02).
    "vanilla": TrainConfig(
        env="mass-spring",
        robot="robotB",
        algo="vanilla",
        backend="drs",
        lr=0.0267,
        pairs=11,
        optimizer="fromage",
        sigma=0.00968,
    ),
    # Tuned under issue 15's protocol (2,000 DRS steps each): docs/results/tuning/mass-spring-gd_naive.json
    # (its c05).
    "gd_naive": TrainConfig(
        env="mass-spring",
        robot="robotB",
        algo="gd",
        backend="drs",
        toi=False,
        lr=0.000103,
        optimizer="fromage",
    ),
    # Tuned under issue 15's protocol: docs/results/tuning/mass-spring-gd_toi.json (its c00).
    "gd_toi": TrainConfig(
        env="mass-spring", robot="robotB", algo="gd", backend="drs", toi=True, lr=0.0012, optimizer="adam"
    ),
}

PRESETS = {"pendulum": PENDULUM_PRESETS, "mass-spring": MASS_SPRING_PRESETS}


def preset(env: str, method: str, robot: str = "robotB") -> TrainConfig:
    """The tuned configuration of ``method`` on ``env`` (for a mass-spring ``robot``, robotB's tuning)."""
    if env not in PRESETS or method not in PRESETS[env]:
        known = ", ".join(f"{e}/{m}" for e, methods in PRESETS.items() for m in methods)
        raise ConfigError(f"no tuned settings for {env}/{method}; there are: {known}")
    config = PRESETS[env][method]
    return config if env == "pendulum" else config.replace(robot=robot)
