"""Differentiable robot simulators in JAX, and (in ``sims.reality``) pymunk models of the real systems."""
