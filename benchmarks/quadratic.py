"""The perturbed quadratic of the Guided-ES paper (Maheswaranathan et al. 2019, Fig. 1b).

f(x) = ‖Ax − b‖²/(2m) with A (m×n) and b drawn from N(0, 1), x₀ = 0, and a biased, noisy surrogate

    s(x) = ∇f(x) + ‖∇f(x)‖·(b̂ + 1.5·n̂_t),

b̂ a fixed random unit vector, n̂_t a fresh random unit vector at every call. Prints f(x_T) − f* per
method after T iterations (``ges-drs bench quadratic`` or ``python -m benchmarks.quadratic``):

- ``guided_es``: Guided-ES, σ = 0.1, α = 0.5, k = 1, β = 2, P = 1, SGD lr 0.2;
- ``plain_es``: the same with α = 1 (the full space only, no guidance) and β = 1, the vanilla ES of the
  reference notebook (brain-research/guided-evolutionary-strategies); its ε has deviation σ/√n per
  coordinate, so E[g] = (β/n)·∇f;
- ``surrogate_sgd``: SGD on the surrogate alone, lr 5e-3.

Each run is one ``jax.lax.scan`` over the strategies' own ``ask``/``tell``, compiled once.
"""

from __future__ import annotations

import json as json_module
import sys
import time
from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp
import numpy as np

from app.errors import ConfigError
from benchmarks.timing import markdown_table
from optimizers import GradientDescent, GuidedES, Strategy
from optimizers.hyperparameters import require_count


@dataclass
class QuadraticBenchmark:
    """Guided-ES, plain ES and surrogate SGD on the perturbed quadratic: f − f* per method."""

    n: int = 1000
    """Dimension of x."""
    m: int = 2000
    """Rows of A (residuals)."""
    seed: int = 0
    """Seed of the problem and of the methods' randomness."""
    iterations: int = 10_000
    """Iterations per method."""
    json: bool = False
    """Print JSON instead of a table."""

    def __post_init__(self) -> None:
        try:
            for name in ("n", "m", "iterations"):
                require_count(f"--{name}", getattr(self, name))
        except ValueError as error:
            raise ConfigError(str(error)) from None


@dataclass(frozen=True)
class PerturbedQuadratic:
    matrix: jax.Array
    """A, (m, n)."""
    target: jax.Array
    """b, (m,)."""
    bias_direction: jax.Array
    """b̂, a unit vector (n,)."""
    optimum: float
    """f* = min f, computed in float64."""

    def cost(self, x: jax.Array) -> jax.Array:
        residual = self.matrix @ x - self.target
        return residual @ residual / (2 * self.target.shape[0])

    def gradient(self, x: jax.Array) -> jax.Array:
        return self.matrix.T @ (self.matrix @ x - self.target) / self.target.shape[0]

    def surrogate(self, x: jax.Array, key: jax.Array) -> jax.Array:
        gradient = self.gradient(x)
        noise = jax.random.normal(key, gradient.shape, gradient.dtype)
        noise_direction = noise / jnp.linalg.norm(noise)
        return gradient + jnp.linalg.norm(gradient) * (self.bias_direction + 1.5 * noise_direction)

    def gap(self, x: jax.Array) -> float:
        """f(x) − f* in float64."""
        matrix, target = np.asarray(self.matrix, np.float64), np.asarray(self.target, np.float64)
        residual = matrix @ np.asarray(x, np.float64) - target
        return float(residual @ residual / (2 * target.size) - self.optimum)


def make_problem(n: int, m: int, seed: int) -> PerturbedQuadratic:
    matrix_key, target_key, bias_key = jax.random.split(jax.random.key(seed), 3)
    matrix = jax.random.normal(matrix_key, (m, n))
    target = jax.random.normal(target_key, (m,))
    bias = jax.random.normal(bias_key, (n,))
    matrix64, target64 = np.asarray(matrix, np.float64), np.asarray(target, np.float64)
    solution = np.linalg.lstsq(matrix64, target64, rcond=None)[0]
    residual = matrix64 @ solution - target64
    optimum = float(residual @ residual / (2 * m))
    return PerturbedQuadratic(matrix, target, bias / jnp.linalg.norm(bias), optimum)


METHODS: dict[str, Strategy] = {
    "guided_es": GuidedES(sigma=0.1, alpha=0.5, beta=2.0, pairs=1, subspace_dim=1, optimizer="sgd", lr=0.2),
    "plain_es": GuidedES(sigma=0.1, alpha=1.0, beta=1.0, pairs=1, subspace_dim=1, optimizer="sgd", lr=0.2),
    "surrogate_sgd": GradientDescent(optimizer="sgd", lr=5e-3),
}


def optimise(strategy: Strategy, problem: PerturbedQuadratic, key: jax.Array, iterations: int) -> jax.Array:
    """x_T after ``iterations`` of surrogate → ask → evaluate → tell, from x₀ = 0, in one compiled scan."""
    strategy_key, surrogate_key = jax.random.split(key)
    theta0 = jnp.zeros(problem.matrix.shape[1])

    def iteration(carry, _):
        state, key = carry
        key, noise_key = jax.random.split(key)
        candidates, state = strategy.ask(state, problem.surrogate(state.mean, noise_key))
        state = strategy.tell(state, candidates, jax.vmap(problem.cost)(candidates))
        return (state, key), None

    @jax.jit
    def run(state, key):
        (state, _), _ = jax.lax.scan(iteration, (state, key), length=iterations)
        return state.mean

    return run(strategy.init(theta0, strategy_key), surrogate_key)


def run_quadratic(n: int = 1000, m: int = 2000, seed: int = 0, iterations: int = 10_000) -> dict[str, float]:
    """f(x_T) − f* for each of ``METHODS``; every method sees the same problem and surrogate noise stream."""
    problem = make_problem(n, m, seed)
    key = jax.random.key(seed + 1)
    return {
        name: problem.gap(optimise(strategy, problem, key, iterations)) for name, strategy in METHODS.items()
    }


def run(config: QuadraticBenchmark) -> int:
    start = time.perf_counter()
    gaps = run_quadratic(config.n, config.m, config.seed, config.iterations)
    seconds = time.perf_counter() - start
    if config.json:
        print(json_module.dumps({"config": asdict(config), "f_minus_f_star": gaps, "wall_s": seconds}))
    else:
        problem = f"n={config.n} m={config.m} seed={config.seed}"
        print(f"perturbed quadratic {problem}: f - f* after {config.iterations} iterations")
        print(markdown_table(["method", "f - f*"], [[name, f"{gap:.5f}"] for name, gap in gaps.items()]))
        print(f"wall time {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    import tyro

    sys.exit(run(tyro.cli(QuadraticBenchmark)))
