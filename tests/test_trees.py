"""`simulation.trees.tied`: the identity in value and derivative, and a leaf that it ties to
an input has a tangent under `jax.jvp` and a batch axis under `jax.vmap` (what lets JAX's
loop transformations settle in one pass over a step's body). `trees.buffered`: fn's values
and derivatives, computed in a loop that the compiled program keeps. `trees.dependence`: the
inputs each output reads, never fewer than its Jacobian's non-zeros."""

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap
from jax.custom_derivatives import SymbolicZero

from btslip_jax.simulation.trees import buffered, dependence, tied

TREE = (jnp.asarray([0.0, np.nan, -np.inf, 2.5]), jnp.asarray(3), jnp.asarray(True))


def test_values_unchanged():
    like = (jnp.asarray([np.nan, 1.0]), 2.0, "a string", None)
    for out in (tied(TREE, like), jax.jit(tied)(TREE, like[:2])):
        np.testing.assert_array_equal(out[0], TREE[0])  # NaN and -inf kept
        assert out[1].dtype == TREE[1].dtype and int(out[1]) == 3 and bool(out[2])
    batched = jax.vmap(lambda l: tied(TREE, l)[0])(jnp.arange(3.0))
    np.testing.assert_array_equal(batched, np.tile(TREE[0], (3, 1)))


def test_identity_derivatives():
    x, like = jnp.asarray([0.5, -2.0]), jnp.asarray([1.0, 7.0, 3.0])
    Jx, Jl = jax.jacfwd(lambda x, l: tied(x, l) ** 2, argnums=(0, 1))(x, like)
    np.testing.assert_array_equal(Jx, np.diag(2 * np.asarray(x)))
    np.testing.assert_array_equal(Jl, np.zeros((2, 3)))
    gx, gl = jax.grad(lambda x, l: jnp.sum(tied(x, l) ** 3), argnums=(0, 1))(x, like)
    np.testing.assert_array_equal(gx, 3 * np.asarray(x) ** 2)
    np.testing.assert_array_equal(gl, np.zeros(3))  # reverse mode through `like` too


def test_tied_leaf_has_a_tangent_and_a_batch_axis():
    seen = {}

    @jax.custom_jvp
    def tangent_probe(x):
        return x

    def probe_jvp(primals, tangents):
        seen["symbolic_zero"] = isinstance(tangents[0], SymbolicZero)
        x = primals[0]
        return x, jnp.zeros_like(x) if seen["symbolic_zero"] else tangents[0]

    tangent_probe.defjvp(probe_jvp, symbolic_zeros=True)

    @custom_vmap
    def batch_probe(x):
        return x

    @batch_probe.def_vmap
    def _(axis_size, in_batched, x):
        seen["batched"] = in_batched[0]
        return x, in_batched[0]

    def f(l, tie):
        zero = jnp.zeros(())  # a carry's start that depends on nothing
        return tangent_probe(tied(zero, l) if tie else zero)

    for tie in (False, True):
        seen.update(symbolic_zero=True, batched=False)  # what a probe not called means
        jax.jvp(lambda l, tie=tie: f(l, tie), (jnp.asarray(1.0),), (jnp.asarray(1.0),))
        assert seen["symbolic_zero"] is not tie
        jax.vmap(lambda l, tie=tie: batch_probe(tied(jnp.zeros(()), l) if tie
                                                 else jnp.zeros(())) + l)(jnp.arange(3.0))
        assert seen["batched"] is tie


def _chain(x, c):
    """A long elementwise chain with several outputs (as a muscle torque is)."""
    y = jnp.exp(c["a"] * jnp.abs(x) ** 3) / (1.0 + x * x)
    return y * c["b"], jnp.tanh(y) + c["n"]


def test_buffered_values_and_derivatives_are_fns():
    x = jnp.linspace(-1.5, 2.0, 7)
    c = {"a": jnp.asarray(-0.7), "b": jnp.asarray(3.0), "n": 2}  # an int leaf stays static
    g = buffered(_chain)
    for out, ref in ((g(c["a"], x, c), _chain(x, c)),
                     (jax.jit(lambda x, a: g(a, x, {**c, "a": a}))(x, c["a"]), _chain(x, c)),
                     (jax.vmap(lambda xi: g(c["a"], xi, c))(x), _chain(x, c))):
        np.testing.assert_allclose(out, ref, rtol=1e-15, atol=0)

    def total(x, a, b):
        return sum(jnp.sum(o) for o in g(a, x, {"a": a, "b": b, "n": 2}))

    def plain(x, a, b):
        return sum(jnp.sum(o) for o in _chain(x, {"a": a, "b": b, "n": 2}))

    args = (x, c["a"], c["b"])
    for d in (jax.grad, jax.jacfwd, jax.hessian):  # reverse, forward, both
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14),
                     d(total, argnums=(0, 1, 2))(*args), d(plain, argnums=(0, 1, 2))(*args))


def test_buffered_is_a_loop_in_the_compiled_program():
    x = jnp.linspace(-1.5, 2.0, 256)
    c = {"a": jnp.asarray(-0.7), "b": jnp.asarray(3.0), "n": 2}
    hlo = {name: jax.jit(lambda x, a, f=f: f(x, {**c, "a": a})).lower(x, c["a"]).compile()
           .as_text() for name, f in (("plain", _chain),
                                      ("buffered", lambda x, c: buffered(_chain)(c["a"], x, c)))}
    assert " while(" not in hlo["plain"]
    assert " while(" in hlo["buffered"]  # XLA cannot count its one trip, so it stays
    # with no traced float among its arguments it is fn itself
    assert buffered(lambda v: v * 2.0)(1.0, 3.0) == 6.0


def test_dependence_covers_the_jacobian():
    """Each output's set holds every input its Jacobian row is non-zero in (at random
    points), through a jitted call, a select and a loop (whose outputs read all of its
    inputs: a set may be larger, never smaller); a constant reads none, an input passed
    through reads itself."""
    def fn(z):
        a, b, c, d = z
        loop = jax.lax.fori_loop(0, 3, lambda i, x: x * 0.5 + d, c)
        return [a * b, jax.jit(jnp.sin)(c) + 1.0, jnp.where(a > 0, b, 0.0), jnp.asarray(3.0), d,
                loop]

    want = [{0, 1}, {2}, {0, 1}, set(), {3}, {2, 3}]
    assert [set(s) for s in dependence(fn, [jnp.zeros(())] * 4)] == want
    for x in np.random.default_rng(0).normal(size=(5, 4)):
        jac = jax.jacfwd(lambda v: jnp.stack(fn(list(v))))(jnp.asarray(x))
        for row, reads in zip(np.asarray(jac), want, strict=True):
            assert set(np.flatnonzero(row)) <= reads
