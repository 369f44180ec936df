"""Discrete-time infinite-horizon LQR via the discrete algebraic Riccati equation.

For ``x[k+1] = A x[k] + B u[k]`` with cost ``sum x^T Q x + u^T R u`` the optimal
feedback is ``u = -K x`` (Davoodi et al. 2019, eqs. 2.23-2.24)::

    K = (B^T P B + R)^-1 B^T P A
    P = Q + A^T (P - P B (B^T P B + R)^-1 B^T P) A

``P`` is computed with the structure-preserving doubling algorithm (SDA), which
converges quadratically for stabilizable ``(A, B)`` and detectable ``(Q, A)``.
:func:`dlqr` is pure JAX (jitted, vmap-able, forward-mode differentiable);
:func:`dlqr_checked` is the NumPy-facing wrapper that validates inputs and the result.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["dlqr", "dlqr_checked", "riccati_rhs", "riccati_residual"]


def _defaults(A, B, Q, R):
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    dtype = jnp.result_type(A, B, 1.0)  # promote ints to the default float
    n, m = B.shape
    Q = jnp.eye(n, dtype=dtype) if Q is None else jnp.asarray(Q, dtype=dtype)
    R = jnp.eye(m, dtype=dtype) if R is None else jnp.asarray(R, dtype=dtype)
    return A.astype(dtype), B.astype(dtype), Q, R


def _sym(X):
    return 0.5 * (X + X.T)


def riccati_rhs(A, B, Q, R, P):
    """Right-hand side ``Q + A^T (P - P B (B^T P B + R)^-1 B^T P) A`` of the DARE.

    Shapes: A: Float[n n], B: Float[n m], Q: Float[n n], R: Float[m m], P: Float[n n].
    """
    PA = P @ A
    PB = P @ B
    S = B.T @ PB + R
    return _sym(Q + A.T @ PA - (A.T @ PB) @ jnp.linalg.solve(S, PB.T @ A))


@jax.jit
def riccati_residual(A, B, Q, R, P):
    """Relative residual ``||P - riccati_rhs(P)|| / max(1, ||P||)`` (Frobenius)."""
    nP = jnp.linalg.norm(P)
    return jnp.linalg.norm(P - riccati_rhs(A, B, Q, R, P)) / jnp.maximum(1.0, nP)


@jax.jit
def dlqr(A, B, Q=None, R=None, *, tol=1e-12, max_iter=200):
    """Discrete-time LQR gain and Riccati solution by the doubling algorithm.

    Args:
        A: Float[n n] state matrix.
        B: Float[n m] input matrix.
        Q: Float[n n] state weight (symmetric PSD); identity if ``None``.
        R: Float[m m] input weight (symmetric PD); identity if ``None``.
        tol: stop when the relative change of ``P`` falls below this.
        max_iter: hard cap on doubling steps.

    Returns:
        ``(K, P)`` with K: Float[m n] (``u = -K x``) and P: Float[n n] symmetric.
        No validity check is done here; use :func:`dlqr_checked` or
        :func:`riccati_residual`. A non-stabilizable pair yields non-finite or
        non-converged ``P``.
    """
    A, B, Q, R = _defaults(A, B, Q, R)
    n = A.shape[0]
    eye = jnp.eye(n, dtype=A.dtype)
    G0 = _sym(B @ jnp.linalg.solve(R, B.T))
    H0 = _sym(Q)

    def step(Ak, Gk, Hk):
        # W = I + G H;  A' = A W^-1 A;  G' = G + A W^-1 G A^T;  H' = H + A^T H W^-1 A
        X = jnp.linalg.solve(eye + Gk @ Hk, jnp.concatenate([Ak, Gk], axis=1))
        WA, WG = X[:, :n], X[:, n:]
        return Ak @ WA, _sym(Gk + Ak @ WG @ Ak.T), _sym(Hk + Ak.T @ Hk @ WA)

    def cond(carry):
        i, _, _, _, err = carry
        # NaN err compares False, so divergence also terminates the loop.
        return (i < max_iter) & (err > tol)

    def body(carry):
        i, Ak, Gk, Hk, _ = carry
        Ak1, Gk1, Hk1 = step(Ak, Gk, Hk)
        err = jnp.linalg.norm(Hk1 - Hk) / jnp.maximum(1.0, jnp.linalg.norm(Hk1))
        return i + 1, Ak1, Gk1, Hk1, err

    init = (0, A, G0, H0, jnp.asarray(jnp.inf, dtype=A.dtype))
    _, _, _, P, _ = jax.lax.while_loop(cond, body, init)
    P = _sym(P)
    K = jnp.linalg.solve(B.T @ P @ B + R, B.T @ P @ A)
    return K, P


def _check_matrix(name, X, shape):
    X = np.asarray(X)
    if X.ndim != 2 or X.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains non-finite entries")
    return X


def dlqr_checked(A, B, Q=None, R=None, *, res_tol=1e-8, **kw):
    """Validated :func:`dlqr` (not jitted): checks shapes and the solution.

    Raises ``ValueError`` on bad shapes, non-symmetric ``Q``/``R``, non-PD ``R``,
    or when the result is not a stabilizing DARE solution (non-finite ``P``,
    relative Riccati residual above ``res_tol``, or spectral radius of
    ``A - B K`` >= 1), which happens when ``(A, B)`` is not stabilizable or the
    iteration did not converge. Returns ``(K, P)`` as NumPy arrays.
    """
    A = np.asarray(A)
    B = np.asarray(B)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be a square 2-D array (n, n), got shape {A.shape}")
    n = A.shape[0]
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B must have shape ({n}, m) to match A, got shape {B.shape}")
    m = B.shape[1]
    if n == 0 or m == 0:
        raise ValueError(f"empty system: A {A.shape}, B {B.shape}")
    _check_matrix("A", A, (n, n))
    _check_matrix("B", B, (n, m))
    if Q is not None:
        Q = _check_matrix("Q", Q, (n, n))
        if not np.allclose(Q, Q.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(Q).max())):
            raise ValueError("Q must be symmetric")
    if R is not None:
        R = _check_matrix("R", R, (m, m))
        if not np.allclose(R, R.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(R).max())):
            raise ValueError("R must be symmetric")
        try:
            np.linalg.cholesky(R)
        except np.linalg.LinAlgError:
            raise ValueError("R must be positive definite") from None

    K, P = dlqr(A, B, Q, R, **kw)
    Aj, Bj, Qj, Rj = _defaults(A, B, Q, R)
    K = np.asarray(K)
    P = np.asarray(P)
    res = float(riccati_residual(Aj, Bj, Qj, Rj, jnp.asarray(P)))
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(K)) and np.isfinite(res)):
        raise ValueError(
            "DARE iteration diverged (non-finite P or residual): (A, B) is likely not stabilizable"
        )
    if not res <= res_tol:
        raise ValueError(
            f"DARE did not converge: relative Riccati residual {res:.3e} > {res_tol:.1e}; "
            "(A, B) may not be stabilizable or (Q, A) not detectable"
        )
    rho = float(np.max(np.abs(np.linalg.eigvals(A - B @ K))))
    if not rho < 1.0:
        raise ValueError(
            f"closed loop A - B K is not stable (spectral radius {rho:.6g} >= 1): "
            "(A, B) is not stabilizable or (Q, A) not detectable"
        )
    return K, P
