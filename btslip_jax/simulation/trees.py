"""Pytree selects: the one tree-wide `jnp.where` of the diffrax step, the engine's lanes and
the samplers (a conditional reset, an accepted trial step, a failed phase)."""

import jax
import jax.numpy as jnp


def where(mask, a, b):
    """jnp.where(mask, x, y) over the leaves x of a and y of b (two pytrees of one structure;
    mask: Bool[] or Bool[L], broadcast against every leaf)."""
    return jax.tree.map(lambda x, y: jnp.where(mask, x, y), a, b)
