"""Pytree selects: the one tree-wide `jnp.where` of the diffrax step, the engine's lanes and
the samplers (a conditional reset, an accepted trial step, a failed phase), `tied`, the
selects that start a loop's carry batched and differentiated like the loop's inputs,
`buffered`, a function whose results XLA must compute once, into buffers, and `dependence`,
which of a function's outputs read which of its inputs."""

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.extend.core import Literal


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
    the sum of `like`'s: linear, so that reverse mode can transpose it (a comparison of
    tangents cannot be), but kept by XLA (0 x is not 0 for every float x), a few additions
    per step's carry leaf and tangent."""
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


def buffered(fn):
    """fn as g(key, *args) = fn(*args), computed as the body of a loop of one trip that XLA
    cannot count (the count depends on key), so that its results are buffers.

    XLA's CPU fusion would otherwise split a long elementwise computation with several
    consumers (nmF's muscle torque, eqs. 2.7-2.13) into many small kernels; each is a loop
    over the batch whose launch costs more than a few lanes' arithmetic (docs/engine.md,
    "Kernels, not arithmetic"). key: a scalar that `jax.vmap` does not batch (a model
    parameter; a batched one makes the loop's count batched, which costs a reduction and
    selects); when it is not traced, the first traced float of args; when there is none,
    fn is called as it is. Derivatives (`jax.jvp`, `jax.grad`, any order) are fn's own,
    unbuffered: a loop with a traced count has no reverse-mode rule. Arguments that are
    not arrays stay static."""
    def call(key, *args):
        dyn, static = eqx.partition((key, args), eqx.is_array)
        if _first_float(dyn) is None:
            return fn(*args)

        def plain(dyn):
            return fn(*eqx.combine(dyn, static)[1])

        @jax.custom_jvp
        def once(dyn):
            trips = jnp.where(jnp.any(jnp.isnan(_first_float(dyn))), 2, 1)  # 1; the same for 2
            zeros = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype),
                                 jax.eval_shape(plain, dyn))
            return jax.lax.fori_loop(0, trips, lambda _, out: plain(dyn), zeros)

        @once.defjvp
        def _(primals, tangents):
            return jax.jvp(plain, primals, tangents)

        return once(dyn)

    return call


def dependence(fn, leaves):
    """For each output leaf of fn(leaves) (leaves: a list of arrays), the frozenset of the
    indices of the leaves it depends on, from fn's jaxpr (traced once, not evaluated): an
    equation's outputs depend on all of its inputs, so the sets may be larger than the true
    dependence (a select of a constant branch, a loop) but never smaller. An empty set
    means that the output's derivative in every leaf is exactly zero."""
    closed = jax.make_jaxpr(fn)(leaves)
    jaxpr = closed.jaxpr
    reads = {v: frozenset({i}) for i, v in enumerate(jaxpr.invars)}

    def of(v):
        return frozenset() if isinstance(v, Literal) else reads.get(v, frozenset())

    for eqn in jaxpr.eqns:
        d = frozenset().union(*(of(v) for v in eqn.invars))
        reads.update((v, d) for v in eqn.outvars)
    return [of(v) for v in jaxpr.outvars]


def _first_float(tree):
    """The first traced or array float leaf of tree (key's own, when it is one), or None."""
    return next((x for x in jax.tree.leaves(tree) if eqx.is_inexact_array(x)), None)
