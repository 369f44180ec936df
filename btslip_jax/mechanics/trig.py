"""sin, cos, atan2 and softplus as plain arithmetic, which XLA's CPU backend vectorizes.

XLA's CPU backend evaluates `jnp.sin`, `jnp.cos` and `jnp.arctan2` by a call to the C
library per element: about 14, 13 and 26 ns for each element of a batch of 256 on this
project's 2-core AMD EPYC, against 0.4 ns for an addition and 2.7 ns for `jnp.exp`, which it
vectorizes (`python benchmarks/trig.py`). A vector-field evaluation of the walker takes a
sine and a cosine of the trunk angle and an arc tangent per leg, so the batched engine spent
about a quarter of each trial step in these calls. The functions here are the C library's
algorithms written with additions, multiplications, divisions and selects (Cephes, after
Cody and Waite), which XLA fuses and vectorizes: the same results to within 2 units in the
last place (`tests/test_trig.py` against numpy), at about a fifth of the time.

Accurate for |x| < 1e5 (sin, cos; the walker's angles are of order one: beyond, the argument
reduction loses about log10(|x| / 1e5) digits) and for every (y, x) (atan2, with the C
library's signed zeros and infinities). JAX differentiates them as it does any arithmetic:
their derivatives are those of the polynomials, within 1e-15 of cos, -sin and
(x dy - y dx) / (x^2 + y^2) (second derivatives within 1e-13). Each function is jitted, so a
program that calls it many times traces it once (a `jax.custom_jvp` rule instead tripled the
engine's tracing time).

`softplus` (Sat's rounded corners, `Muscle.stimulation`) is there for the same reason: its
log1p is a C-library call per element (about 10 ns), and the batched engine evaluates both
of Sat's branches (the smoothing width is a traced parameter), several times per trial step.

References: S. L. Moshier, Cephes Math Library (sin.c, atan.c), 1984-2000; W. J. Cody,
W. Waite, "Software Manual for the Elementary Functions" (1980), ch. 8 and 11.
"""

import jax
import jax.numpy as jnp
import numpy as np

# pi / 2 in three parts, the first two with 33 significant bits (fdlibm's pio2_1, pio2_2,
# pio2_2t): q * _PIO2_1 and q * _PIO2_2 are exact for integers |q| < 2^20
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624879595063154e-21
_SIN = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
        -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
        2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (1.0, 2.485846490142306297962e1, 1.650270098316988542046e2,
           4.328810604912902668951e2, 4.853903996359136964868e2, 1.945506571482613964425e2)
_REDUCE = 0.66  # Cephes' atan: above, atan t = pi/4 + atan((t - 1) / (t + 1))
_MOREBITS = 6.123233995736765886130e-17  # pi / 2 - fl(pi / 2)


def _horner(z, coeffs):
    acc = coeffs[0]
    for c in coeffs[1:]:
        acc = acc * z + c
    return acc


@jax.jit
def sincos(x):
    """(sin x, cos x) of x (rad), as arrays of x's shape."""
    x = jnp.asarray(x, float)
    q = jnp.round(x * (2.0 / np.pi))  # x = q pi/2 + r, |r| <= pi/4
    r = ((x - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3
    z = r * r
    s = r + r * z * _horner(z, _SIN)
    c = 1.0 - 0.5 * z + z * z * _horner(z, _COS)
    k = q.astype(int) & 3  # the quadrant: sin x = s, c, -s, -c
    swap = (k & 1) == 1
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, -s, c)
    return jnp.where(k >= 2, -sin, sin), jnp.where(k >= 2, -cos, cos)


def _atan_unit(t):
    """atan(t) for 0 <= t <= 1 (Cephes' reduction: t > 0.66 via pi/4 + atan((t-1)/(t+1)))."""
    big = t > _REDUCE
    u = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = u * u
    a = u + u * (z * _horner(z, _ATAN_P) / _horner(z, _ATAN_Q))
    return jnp.where(big, (a + 0.5 * _MOREBITS) + np.pi / 4, a)  # the small part first


@jax.jit
def atan2(y, x):
    """The angle of the vector (x, y) (rad, in [-pi, pi]), as `jnp.arctan2`."""
    y, x = jnp.asarray(y, float), jnp.asarray(x, float)
    ay, ax = jnp.abs(y), jnp.abs(x)
    lo, hi = jnp.minimum(ay, ax), jnp.maximum(ay, ax)
    # lo / hi in [0, 1]: 0 at the origin, 1 where both are infinite
    t = jnp.where(jnp.isinf(lo), 1.0, lo / jnp.where(hi == 0, 1.0, hi))
    a = _atan_unit(t)
    # the octant: 0 + a, pi/2 - a (|y| > |x|), pi/2 + a (and x < 0), pi - a (x < 0), each
    # offset's small part added first
    steep, left = ay > ax, jnp.signbit(x)
    quarters = jnp.where(left, 2.0 - steep, 1.0 * steep)
    a = (quarters * _MOREBITS + jnp.where(steep != left, -a, a)) + quarters * (np.pi / 2)
    return jnp.where(jnp.signbit(y), -a, a)


_LOG1P_TERMS = 17  # terms of atanh's series: (1/9)^17 / 35 < 2e-18


@jax.jit
def softplus(x):
    """log(1 + e^x), as `jax.nn.softplus`: max(x, 0) + log1p(e^-|x|), with log1p(y) =
    2 atanh(y / (2 + y)) summed as a series (y / (2 + y) <= 1/3 for y in [0, 1]). Both
    pieces take the branch x <= 0 at x = 0, so the derivative there is 1/2."""
    x = jnp.asarray(x, float)
    up = x > 0
    y = jnp.exp(jnp.where(up, -x, x))
    s = y / (2.0 + y)
    w = s * s
    series = _horner(w, tuple(1.0 / (2 * n + 1) for n in range(_LOG1P_TERMS - 1, -1, -1)))
    return jnp.where(up, x, 0.0) + 2.0 * s * series


def sin(x):
    """sin x (x in rad)."""
    return sincos(x)[0]


def cos(x):
    """cos x (x in rad)."""
    return sincos(x)[1]
