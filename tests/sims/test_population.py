"""The population path across several JAX devices, in a subprocess that starts JAX with two host devices:
the simulators' population functions and the trainer's DRS backend that calls them."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    from app.compile_cache import enable_compilation_cache
    enable_compilation_cache()  # GES_DRS_COMPILE_CACHE, as tests/conftest.py set it for this run
    from sims import mass_spring, pendulum
    assert len(jax.devices()) == 2, jax.devices()
    keys = jax.random.split(jax.random.key(0), 43)
    robots = jax.vmap(lambda k: mass_spring.init_params("robotB", k))(keys)
    sharded = mass_spring.population_loss("robotB", robots, toi=True, steps=120, chunk=8)
    plain = jax.vmap(lambda p: mass_spring.simulate("robotB", p, toi=True, steps=120).loss)(robots)
    np.testing.assert_allclose(np.asarray(sharded), np.asarray(plain), atol=1e-5)
    swings = jax.vmap(pendulum.init_params)(keys)
    sharded = pendulum.population_cost(swings, steps=100, chunk=8)
    plain = jax.vmap(lambda p: pendulum.simulate(p, steps=100).cost)(swings)
    np.testing.assert_allclose(np.asarray(sharded), np.asarray(plain), rtol=1e-5)
    print("ok", sharded.shape)

    # The trainer's DRS backend takes the same path: a population large enough is split over both devices.
    # In float64: the population's step and the one drs_cost differentiates sum the springs in another
    # order, and in float32 the naive contact rule amplifies that rounding to ~1e-3 on the odd member.
    from app.config import TrainConfig
    from app.backends import make_backend
    from app.tasks import make_task
    with jax.enable_x64(True):
        for config, size in (
            (TrainConfig(env="mass-spring", robot="robotB", algo="vanilla", backend="drs"), 256),
            (TrainConfig(env="pendulum", algo="vanilla", backend="drs"), 128),
        ):
            task = make_task(config)
            assert task.theta0.dtype == np.float64
            thetas = task.theta0 + 0.01 * jax.random.normal(jax.random.key(1), (size, task.theta0.size))
            costs = make_backend(task, config).population_cost(thetas)
            costs = costs[0] if isinstance(costs, tuple) else costs  # the pendulum's rig costs follow
            assert len(costs.sharding.device_set) == 2, costs.sharding
            plain = jax.vmap(task.drs_cost(False))(thetas)
            np.testing.assert_allclose(np.asarray(costs), np.asarray(plain), rtol=1e-9, atol=1e-12)
            print("backend ok", config.env, costs.shape)
    """
)


def test_population_split_over_two_host_devices_equals_plain_vmap():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    result = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=240
    )
    assert result.returncode == 0, result.stderr
    assert "ok (43,)" in result.stdout
    assert "backend ok mass-spring (256,)" in result.stdout and "backend ok pendulum (128,)" in result.stdout
