"""Evaluate a per-member function over a population of parameters, fast on a CPU.

A plain ``jax.vmap`` over a few hundred rollouts falls out of cache: the measured throughput of the robotB
simulator halves from P = 64 to P = 256. So the population is cut into chunks of ``chunk`` members,
vmapped within a chunk and looped over chunks with ``lax.map``; and when JAX sees several devices (several
host CPU devices with ``XLA_FLAGS=--xla_force_host_platform_device_count=N``, or GPUs) the chunks are
split across them with ``shard_map``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DEFAULT_CHUNK = 64
MIN_CHUNKS_PER_DEVICE = 2
_AXIS = "population"


def _pad_to_multiple(tree, multiple: int):
    size = jax.tree.leaves(tree)[0].shape[0]
    padded = -(-size // multiple) * multiple
    if padded == size:
        return tree
    # Repeat the first member rather than padding with zeros: its result is valid and then dropped.
    return jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], padded - size, axis=0)]), tree)


def _chunked(member_fn: Callable, chunk: int):
    def run(batch):
        size = jax.tree.leaves(batch)[0].shape[0]
        width = min(chunk, size)
        chunks = jax.tree.map(lambda a: a.reshape((size // width, width, *a.shape[1:])), batch)
        out = jax.lax.map(jax.vmap(member_fn), chunks)
        return jax.tree.map(lambda a: a.reshape((size, *a.shape[2:])), out)

    return run


@functools.cache
def _compiled(member_fn: Callable, chunk: int, devices: tuple) -> Callable:
    run = _chunked(member_fn, chunk)
    if len(devices) == 1:
        # Padding and the final cut inside the one program: done eagerly they were a dozen dispatches
        # per call, milliseconds beside a small population's rollouts.
        def padded_run(batch):
            size = jax.tree.leaves(batch)[0].shape[0]
            out = run(_pad_to_multiple(batch, min(chunk, size)))
            return jax.tree.map(lambda a: a[:size], out)

        return jax.jit(padded_run)
    mesh = Mesh(np.array(devices), (_AXIS,))
    spec = PartitionSpec(_AXIS)
    # check_vma=False: the simulators' scans start from constant initial states, which shard_map's
    # varying-axis check would otherwise reject as differing from the per-device carry.
    sharded = jax.shard_map(run, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
    return jax.jit(sharded, in_shardings=NamedSharding(mesh, spec))


def map_population(member_fn: Callable, batch, *, chunk: int = DEFAULT_CHUNK, devices=None):
    """Apply ``member_fn`` (a pure function of one member's parameters) to every member of ``batch``.

    ``batch`` is a pytree whose leaves share a leading population axis. Pass the same ``member_fn`` object
    on every call (a module-level function, or one from a ``functools.cache``'d factory): its compiled form
    is cached by identity.
    Results equal ``jax.vmap(member_fn)(batch)`` up to float rounding.
    """
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    devices = tuple(jax.devices() if devices is None else devices)
    size = jax.tree.leaves(batch)[0].shape[0]
    # Splitting pays only when every device gets several chunks: on two host devices of this 2-core
    # machine, robotB at P = 64 ran 3,300 rollouts/s on one device against 2,700 on two, at P = 256
    # 2,800 against 4,000.
    devices = devices[: max(1, min(len(devices), size // (MIN_CHUNKS_PER_DEVICE * chunk)))]
    width = min(chunk, -(-size // len(devices)))
    if len(devices) == 1:
        return _compiled(member_fn, width, devices)(batch)
    padded = _pad_to_multiple(batch, width * len(devices))
    out = _compiled(member_fn, width, devices)(padded)
    return jax.tree.map(lambda a: a[:size], out)


def as_float_params(params: Mapping, shapes: Mapping[str, tuple[int, ...]]) -> dict[str, jax.Array]:
    """The policy arrays named in ``shapes`` in one floating dtype (integers promote to JAX's float)."""
    arrays = {key: jnp.asarray(params[key]) for key in shapes}
    dtype = jnp.result_type(*arrays.values())
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.zeros(()).dtype
    return {key: value.astype(dtype) for key, value in arrays.items()}


def check_population_shapes(params: Mapping, shapes: Mapping[str, tuple[int, ...]]) -> None:
    """Raise ``ValueError`` unless every array of ``params`` is ``(population, *shape)``, one population."""
    sizes = set()
    for key, shape in shapes.items():
        given = np.shape(params[key]) if key in params else "missing"
        if key not in params or tuple(given[1:]) != tuple(shape):
            raise ValueError(f"params[{key!r}] must have shape (population, *{shape}), got {given}")
        sizes.add(given[0])
    if len(sizes) != 1:
        raise ValueError(f"params arrays disagree on the population size: {sorted(sizes)}")
