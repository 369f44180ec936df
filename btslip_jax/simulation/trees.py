"""Pytree selects: the one tree-wide `jnp.where` of the diffrax step, the engine's lanes and
the samplers (a conditional reset, an accepted trial step, a failed phase), and `tied`, the
selects that start a loop's carry batched and differentiated like the loop's inputs."""

import equinox as eqx
import jax
import jax.numpy as jnp


def where(mask, a, b):
    """jnp.where(mask, x, y) over the leaves x of a and y of b (two pytrees of one structure;
    mask: Bool[] or Bool[L], broadcast against every leaf)."""
    return jax.tree.map(lambda x, y: jnp.where(mask, x, y), a, b)


def tied(tree, like):
    """tree, unchanged, with each leaf batched (`jax.vmap`) and given a tangent (`jax.jvp`;
    zeros where it had none) wherever a float array leaf of the pytree `like` is.

    For a loop's initial carry: a carry that starts without a batch axis or a tangent and
    gains one in the body makes JAX transform the body again (`lax.scan` and
    `lax.while_loop` iterate their jvp and batching rules to a fixed point), and the body of
    a step is three diffrax solves, seconds of tracing each (docs/cli.md, "The first run").
    The selects that tie the leaves to `like` choose between equal values; XLA removes them,
    and with them the sum that `like` enters by. The tangents are tied by adding zero times
    `like`'s: linear, so that reverse mode can transpose it (a comparison of tangents
    cannot be)."""
    leaves = [jnp.sum(x) for x in jax.tree.leaves(like) if eqx.is_inexact_array(x)]
    return _tied(tree, sum(leaves) if leaves else jnp.zeros(()))


@jax.custom_jvp
def _tied(tree, ref):
    same = ref == ref
    return jax.tree.map(lambda x: jnp.where(same, x, x), tree)


@_tied.defjvp
def _tied_jvp(primals, tangents):
    tree, ref = primals
    dtree, dref = tangents
    zero = 0.0 * dref  # batched like the tangents, and linear in them (`jax.grad` transposes it)
    return _tied(tree, ref), jax.tree.map(
        lambda d: d if d.dtype == jax.dtypes.float0 else d + zero.astype(d.dtype), dtree)
