"""Flat parameter vectors for policies stored as dicts of arrays.

The layout is that of ``jax.flatten_util.ravel_pytree`` on a dict: keys in sorted order, each array
flattened in C order, so optimisers (which see flat vectors) and simulators (which see dicts) agree.
NumPy only, so that worker processes of the reality models need not import JAX.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np


def flat_size(shapes: Mapping[str, tuple[int, ...]]) -> int:
    return sum(math.prod(shape) for shape in shapes.values())


def flatten(params: Mapping[str, np.ndarray]) -> np.ndarray:
    return np.concatenate([np.ravel(np.asarray(params[key])) for key in sorted(params)])


def unflatten(flat: np.ndarray, shapes: Mapping[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    """Split ``flat`` into arrays of ``shapes``; raise ``ValueError`` when its length does not fit."""
    flat = np.asarray(flat)
    expected = flat_size(shapes)
    if flat.shape != (expected,):
        raise ValueError(f"flat parameter vector has shape {flat.shape}, expected ({expected},)")
    params, offset = {}, 0
    for key in sorted(shapes):
        size = math.prod(shapes[key])
        params[key] = flat[offset : offset + size].reshape(shapes[key])
        offset += size
    return params
