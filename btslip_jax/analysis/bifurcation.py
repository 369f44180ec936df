"""Special points of a gait branch: stability, location, and their exact sensitivities.

A special point is where a test function (`augmented.TESTS`) changes sign between two points
of a branch. `locate` finds it along the arclength by an Illinois (regula falsi) iteration,
each trial point corrected back onto the branch, to 1e-9 max(1, |p|) in the parameter
(the bracket in the arclength is 1e-6 wide at most, which at a fold, where p is quadratic in
the arclength, puts p far closer). A located point is kept if its multipliers confirm it: a
real multiplier at -1 (period doubling), a complex pair on the unit circle (Neimark-Sacker:
the bialternate test also vanishes where two real multipliers have product 1, a neutral
saddle, which is dropped), a real multiplier at +1 (unit_multiplier).

`special_sensitivity` differentiates a special point's location with respect to another
parameter by the implicit function theorem on the minimally augmented system
G(zeta, q) = [F(zeta; q); psi(zeta; q)] = 0 (forward mode over the forward-mode Jacobians
inside psi); `relocate` finds the special point again for a changed model (the check of the
former by central differences).
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.augmented import (
    TESTS,
    Lanes,
    System,
    evaluate,
    tangent,
    tests,
)
from btslip_jax.analysis.branch import SpecialPoint
from btslip_jax.mechanics.model import parameters, replace

CONFIRM = 1e-3
"""How close (in modulus) a located point's multiplier must be to the crossing it claims."""


def multipliers(A):
    """Eigenvalues of A: Float[5 5] by decreasing modulus."""
    lam = np.linalg.eigvals(np.asarray(A))
    return lam[np.argsort(-np.abs(lam), kind="stable")]


def _others(mult, neutral):
    """The multipliers but the neutral one (the closest to 1) of a model whose gaits form a
    family by speed."""
    m = np.asarray(mult)
    return np.delete(m, np.argmin(np.abs(m - 1))) if neutral else m


def stable(mult, neutral):
    """Every multiplier inside the unit circle, the neutral one excepted."""
    return bool(np.all(np.abs(_others(mult, neutral)) < 1))


def active_tests(system: System):
    """Indices of the tests that mark special points of this system: the unit-multiplier
    test only where it is not the fold test itself (all five section components unknown)."""
    unit = system.free_gain is not None or system.neutral
    return [k for k in range(len(TESTS)) if k != 1 or unit]


def classify(test, mult, neutral):
    """The kind of a located point of test `test`, or None where its multipliers do not
    confirm it."""
    m = _others(mult, neutral)
    kind = TESTS[test]
    if kind == "fold":
        return kind
    # a multiplier within CONFIRM of +-1 (at the crossing a double one may split into a
    # pair 1 +- i eps)
    if kind == "unit_multiplier":
        return kind if np.any(np.abs(m - 1) < CONFIRM) else None
    if kind == "period_doubling":
        return kind if np.any(np.abs(m + 1) < CONFIRM) else None
    # the bialternate test vanishes with any product lambda_i lambda_j = 1: a conjugate pair
    # on the unit circle only where the product nearest 1 is such a pair's
    i, j = np.triu_indices(len(m), 1)
    k = np.argmin(np.abs(m[i] * m[j] - 1))
    a, b = m[i[k]], m[j[k]]
    pair = abs(a.imag) > 1e-6 and abs(a - np.conj(b)) < 1e-9 + 1e-6 * abs(a) and \
        abs(a - 1) > CONFIRM  # not a double 1 split into a pair
    return kind if pair and abs(abs(a) - 1) < CONFIRM else None


def locate(lanes, intervals, max_iter=60, p_tol=1e-9, sigma_tol=1e-6):
    """The special points of `intervals` (dicts: lane, index, test, zeta and t of the point
    before, the arclength bracket [a, b] along t, the test's values fa, fb there), located
    by Illinois on the arclength, in batches of the lanes' size. Returns one list of
    SpecialPoints per lane."""
    out = [[] for _ in range(lanes.B)]
    B = lanes.B
    for start in range(0, len(intervals), B):
        chunk = intervals[start:start + B]
        rows = chunk + [chunk[-1]] * (B - len(chunk))
        idx = np.array([iv["lane"] for iv in rows])
        systems = jax.tree.map(lambda a, idx=idx: a[idx], lanes.stacked)
        systems = eqx.tree_at(lambda s: s.w, systems,
                              jnp.asarray(np.stack([iv["w"] for iv in rows])))
        z0 = np.stack([iv["zeta"] for iv in rows])
        t = np.stack([iv["t"] for iv in rows])
        k = np.array([iv["test"] for iv in rows])
        a, b = np.array([iv["a"] for iv in rows]), np.array([iv["b"] for iv in rows])
        fa, fb = np.array([iv["fa"] for iv in rows]), np.array([iv["fb"] for iv in rows])
        pa, pb = z0[:, 5] + a * t[:, 5], z0[:, 5] + b * t[:, 5]
        scale = np.asarray(lanes.stacked.scale)[idx, 5]
        best = [None] * B
        live = np.ones(B, bool)
        live[len(chunk):] = False
        for _ in range(max_iter):
            width = np.abs(b - a)
            p_abs = np.abs(scale * pb)
            live &= ~((width < sigma_tol) & (np.abs(scale * (pb - pa)) <=
                                             p_tol * np.maximum(1, p_abs)))
            live &= width > 1e-14
            if not live.any():
                break
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            c = np.where(fb != fa, b - fb * (b - a) / np.where(fb != fa, fb - fa, 1), (a + b) / 2)
            d = np.minimum(1e-12, (hi - lo) / 4)
            c = np.clip(c, lo + d, hi - d)
            r = lanes.correct(z0 + c[:, None] * t, t, np.sum(t * z0, 1) + c,
                              np.where(live, lanes.settings["max_iter"], 0), systems)
            fc = r["tests"][np.arange(B), k]
            for i in np.flatnonzero(live):
                if not r["converged"][i]:
                    live[i] = False
                    continue
                if best[i] is None or abs(fc[i]) <= abs(best[i][1]):
                    best[i] = ({key: v[i] for key, v in r.items()}, fc[i])
                if np.sign(fc[i]) * np.sign(fb[i]) < 0:
                    a[i], fa[i], pa[i] = b[i], fb[i], pb[i]
                else:
                    fa[i] /= 2
                b[i], fb[i], pb[i] = c[i], fc[i], r["zeta"][i, 5]
        for i, iv in enumerate(chunk):
            if best[i] is None:
                continue
            rec, f = best[i]
            system = lanes.systems[iv["lane"]]
            mult = multipliers(rec["A"])
            kind = classify(iv["test"], mult, system.neutral)
            pt = system.point(rec["zeta"])
            if kind is None or pt is None:
                continue
            p, S, U = pt
            out[iv["lane"]].append(SpecialPoint(kind, p, S, U, mult, iv["index"],
                                                rec["zeta"], float(f)))
    for i, sp in enumerate(out):
        out[i] = sorted(_distinct(sp), key=lambda s: s.index)
    return out


_RANK = {"fold": 0, "unit_multiplier": 1, "period_doubling": 2, "neimark_sacker": 3}


def _distinct(points):
    """One special point per location: a unit multiplier at a fold is the fold's own, and a
    Neimark-Sacker test that vanishes where a real multiplier passes +1 (its product with
    the neutral one is 1) is that crossing's; the first kind of `_RANK` is kept."""
    kept = []
    for s in sorted(points, key=lambda s: _RANK[s.kind]):
        if s.kind in ("unit_multiplier", "neimark_sacker") and any(
                k.kind in ("fold", "unit_multiplier") and k.kind != s.kind and
                abs(s.p - k.p) <= 1e-6 * max(1, abs(k.p)) for k in kept):
            continue
        kept.append(s)
    return kept


def lane_at(branch, zeta, **changes) -> Lanes:
    """One lane of the augmented system of `branch` (its unknowns and units), of its model
    with `replace` changes, its unfolding direction (a neutral model's) taken at zeta."""
    st = branch.settings
    model = replace(branch.model, **changes) if changes else branch.model
    speed = st["pinned_speed"] if st["pinned_speed"] is not None else 1.0
    system = System(model, jnp.asarray(speed), jnp.eye(5)[0],
                    jnp.asarray(np.r_[np.ones(5), st["scale"]]), branch.param, st["free_gain"],
                    st["neutral"], st["period"])
    lanes = Lanes([system], st)
    lanes.unfold_at(zeta)
    return lanes


def _check_wrt(branch, wrt):
    valid = [n for n in parameters(branch.model) if n != branch.param]
    if wrt not in valid:
        raise ValueError(f"wrt must be a parameter of the model other than {branch.param!r}; "
                         f"valid: {', '.join(valid)}")


@eqx.filter_jit
def _augmented_jacobian(system, zeta, q, ref, wrt, test):
    def G(zeta, q):
        s = dataclasses.replace(system, model=replace(system.model, **{wrt: q}))
        ev = evaluate(s, zeta)
        return jnp.concatenate([ev.F, tests(ev.Fzeta, ev.A, ref, s.neutral)[test][None]])

    return jax.jacfwd(G, argnums=(0, 1))(zeta, q)


def special_sensitivity(branch, special: SpecialPoint, wrt):
    """d(special point)/d(wrt), wrt another `parameters` name of the branch's model, by the
    implicit function theorem on [F; psi] = 0 (psi: the special point's test function).

    Returns {"dp": d p*/d wrt (units of the branch parameter per unit of wrt), "dS":
    Float[5] d S*/d wrt, "wrt": wrt, "value": the value of wrt}.
    """
    _check_wrt(branch, wrt)
    system = lane_at(branch, special.zeta).systems[0]
    q = parameters(branch.model)[wrt]
    test = TESTS.index(special.kind)
    ref = jnp.asarray(_direction(branch, special))
    Gz, Gq = _augmented_jacobian(system, jnp.asarray(special.zeta), jnp.asarray(q), ref, wrt,
                                 test)
    dzeta = -np.linalg.solve(np.asarray(Gz), np.asarray(Gq))
    dz = np.asarray(system.scale) * dzeta
    D = system.selection()[0]
    return {"dp": float(dz[5]), "dS": D[:5] @ dz, "wrt": wrt, "value": q}


def relocate(branch, special: SpecialPoint, sigma_tol=1e-6, **changes) -> SpecialPoint:
    """The special point `special` of `branch` found again for the model with `changes`
    (`replace` keywords): corrected from the old point, then located along the new branch
    in a bracket widened until the test function changes sign, to `sigma_tol` in the
    arclength (`locate`; at a fold p is quadratic in the arclength, S linear: a small
    sigma_tol locates S). Raises RuntimeError where it cannot be bracketed."""
    lanes = lane_at(branch, special.zeta, **changes)
    test = TESTS.index(special.kind)
    t = _direction(branch, special)
    r = lanes.on_arc(np.asarray(special.zeta), t, 0.0)
    if not r["converged"]:
        raise RuntimeError(f"relocate: no gait near the special point for {changes}")
    z1, t1 = r["zeta"], tangent(r["Fzeta"], t)
    width = 1e-4
    for _ in range(8):
        fa, fb = (_test_at(lanes, z1, t1, s, test) for s in (-width, width))
        if fa is not None and fb is not None and np.sign(fa) * np.sign(fb) < 0:
            found = locate(lanes, [{"lane": 0, "index": special.index, "test": test,
                                    "zeta": z1, "t": t1, "a": -width, "b": width,
                                    "fa": fa, "fb": fb, "w": lanes.systems[0].w}],
                           sigma_tol=sigma_tol)[0]
            if found:
                return found[0]
            break
        width *= 4
    raise RuntimeError(f"relocate: the {special.kind} could not be bracketed for {changes}")


def _direction(branch, special):
    """The branch's direction at a special point: its chord there, Float[6] unit."""
    i = min(special.index, len(branch) - 2)
    t = branch.zeta[i + 1] - branch.zeta[i]
    return t / np.linalg.norm(t)


def _test_at(lanes, z, t, sigma, test):
    """The test function `test` at arclength sigma along t from z (None: no gait there)."""
    r = lanes.on_arc(z, t, sigma)
    return float(r["tests"][test]) if r["converged"] else None
