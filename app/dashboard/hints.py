"""The help text of every control (viser shows it on hover): what it does in plain words, the formula
where there is one, and a "Try this" with what to expect. docs/concepts.md says the same at more length.

Keyed by the names the control panel registers its widgets under; ``tests/dashboard/test_dashboard_lesson.py``
checks that every widget of a built panel has one.
"""

from __future__ import annotations

HINTS: dict[str, str] = {
    # Run
    "Start": "Train continuously, one iteration after another. Try this: press Pause, then Start; the "
    "episode counter stops and resumes.",
    "Pause": "Stop after the iteration in flight (it is still recorded). Try this: pause, change α, "
    "press Step: the events box shows the change at that iteration.",
    "Step": "Run exactly one iteration (2P + 1 episodes), then pause; the scene then also draws the 2P "
    "perturbed policies θ ± ε the iteration tried, as thin lines (green: cheaper than the centroid, red: "
    "dearer). Try this: press it a few times and watch the cost curve grow one point at a time.",
    "Reset": "Start a new run from the initial policy θ0 with the current settings; earlier curves stay "
    "in the plot for comparison. Try this: set α = 1, Reset, and compare with the Guided-ES curve.",
    "Race": "Guided-ES, Vanilla-ES and CMA-ES side by side from the same θ0, each at its tuned settings, "
    "to the same episode budget. Try this: press it and watch which robot learns first; a result card "
    "says how many episodes each needed.",
    # Task
    "environment": "The robot to train. Switching applies that environment's tuned Guided-ES settings "
    "and starts a new run. Try this: choose mass-spring robotB; the robot should start to walk right.",
    "algo": "Guided-ES samples around simulator gradients; Vanilla-ES samples every direction alike; "
    "CMA-ES adapts its sampling distribution; GD follows the simulator's gradient alone (real episodes "
    "only measure it). Try this: Vanilla-ES on the pendulum; it needs many more episodes.",
    "seed": "The random seed of θ0, the noise and the reality model. A new seed starts a new run. Try "
    "this: seed 1; the curve differs in detail but falls the same way.",
    "episodes_budget": "Pause once this many real episodes have been spent (0: never). Episodes are "
    "what a real robot pays for. Try this: 200; training stops there.",
    "cma_diagonal": "CMA-ES learns one variance per parameter instead of a full covariance (kept on for "
    "the pendulum: a full one on 4,801 parameters is too slow). Try this: on a robot, untick it; "
    "iterations get slower.",
    # Strategy
    "alpha": "How much of the search is blind. Perturbations ε ~ N(0, σ²Σ), Σ = (α/n)·I + ((1−α)/k)·UUᵀ: "
    "α of the variance goes to all n directions, 1 − α to the k simulator directions U. α = 1 is plain "
    "ES. Try this: set α = 1 and press Reset: the new curve needs more episodes than Guided-ES's.",
    "sigma": "How far the perturbations reach. Guided-ES: their total length (E‖ε‖² = σ²); Vanilla-ES "
    "and CMA-ES: per parameter (E‖ε‖² = nσ²). Try this: 10 × larger; the cost gets noisy and may rise.",
    "beta": "Scale of the gradient estimate g = β/(2σ²P)·Σᵢ εᵢ·(f(θ+εᵢ) − f(θ−εᵢ)). Try this: halve it; "
    "steps shrink (with Fromage, which normalises the step, hardly anything changes).",
    "lr": "Learning rate: how far θ moves along the estimate each iteration (CMA-ES: its mean step). Try "
    "this: 10 × larger; faster at first, then unstable.",
    "pairs": "P antithetic pairs θ ± εᵢ per iteration: 2P + 1 episodes (the +1 measures the centroid). "
    "Try this: P = 5; a smoother estimate, but each iteration costs 11 episodes.",
    "k": "Guided-ES keeps the last k simulator directions (surrogates) and searches their span U. Try "
    "this: k = 1; only the newest surrogate guides the search.",
    "optimizer": "How the estimate becomes a step (optax). Fromage normalises it per group; Adam adapts "
    "per parameter. Try this: sgd with the same lr; the steps follow |g| and may explode.",
    "surrogate": "Where the simulator's direction comes from: gradient = ∇f_sim(θ); shooting = θ_sim − θ "
    "after T_sim optimiser steps inside the simulator. Try this: gradient; each iteration costs fewer "
    "simulator rollouts (see the stats).",
    "sim_steps": "T_sim: optimiser steps the shooting surrogate takes inside the simulator (each one "
    "simulator rollout, no real episode). Try this: 5; a shorter, less informed direction.",
    "sim_lr": "The learning rate of those T_sim steps inside the simulator (0: the strategy's lr, as in "
    "the paper's code). Try this: 10 × larger; the shooting direction overshoots and the cosine in the "
    "lower plot drops.",
    "toi": "Mass-spring contact for the surrogates: naive (as in the paper; its gradients can point the "
    "wrong way) or time-of-impact (TOI, correct gradients). Evaluation stays on the naive simulator. Try "
    "this: tick it on robotB; the surrogate–ES cosine rises.",
    # Evaluation
    "backend": "Where the episodes that decide each update run: the simulator itself, the reality model "
    "(a pymunk pendulum with friction, motor lag, latency, noise), or the hardware rig. Try this: "
    "Simulated (DRS); the cost drops lower, but that policy may not work on the reality model.",
    "gap": "How different the reality model is from the simulator: 0 = identical, 1 = the measured rig, "
    "2 = exaggerated. Try this: 2 with overlay on; the solid and ghost pendulums swing apart.",
    "port": "The rig's serial port: a device path (/dev/ttyACM0) or a pyserial URL (socket://host:port); "
    "empty: the built-in emulator. Try this: leave it empty and press Connect.",
    "Connect": "Evaluate on the rig at the port above (again: reconnect); the line below says how it "
    "went, and training moves to the rig only once it answers. Try this: Connect with the port empty.",
    # View
    "speed": "Replay speed of the 3D scene: 1 = real time, 0 freezes it (and stops its updates). Try "
    "this: 0.25; watch the springs contract in slow motion.",
    "overlay": "Also draw the same policy on the other model as a faint ghost (the reality model when "
    "evaluating on the simulator, and vice versa): the sim-to-real gap made visible. Try this: tick it "
    "and raise the gap.",
    "Frame camera": "Put the camera back on the robot (side view, the robot about a third of the view "
    "wide). Try this: orbit with the mouse, then press it.",
    # Lesson
    "Next in the lesson": "Apply the next step of the class sequence (docs/lesson.md): its settings, and a "
    "new run or the race. Try this: press it at the start of a class; the text above says what to watch.",
    "Rewind the lesson": "Go back to before the first step of the lesson (nothing else changes). Try this: "
    "press it, then Next in the lesson, to start the sequence again.",
    # Runs
    "save_name": "Name of the copy that Save run makes under the runs directory (letters, digits, . _ -). "
    "Try this: type demo-1 and press Save run.",
    "Save run": "Copy the current run directory under the name above; resume it later with Load run or "
    "`ges-drs train --resume`. Try this: save, then load it: training continues where it was.",
    "run": "A saved run to continue. Try this: pick one and press Load run.",
    "Load run": "Continue the chosen run (a copy of it) from its last checkpoint. Try this: load a saved "
    "run; its curve continues from its last iteration.",
    # Presenter
    "token": "The presenter token printed by `ges-drs dashboard --share-lan`, shown as bullets so that the "
    "projector never displays it. Try this: paste it and press Unlock; the controls become live.",
    "Unlock": "Check the token on the server and make the controls live for this browser. Try this: "
    "paste the printed token and press Unlock.",
}


def hint(name: str) -> str:
    """The help text of control ``name``; ``KeyError`` names a control that has none (a test catches it)."""
    if name not in HINTS:
        raise KeyError(f"control {name!r} has no help text in app/dashboard/hints.py")
    return HINTS[name]
