"""Basin boundaries: adaptive refinement of a (phi, phid) basin, basin entropy and the
uncertainty exponent.

A basin's area is set by its boundary, and most cells of a fine grid lie far from it.
`refine_basin` walks a coarse lattice of the fine grid and then, level by level (one batched
engine call each), only the lattice points inside cells whose corners disagree, halving the
lattice spacing down to the fine grid, where no agreeing pair of lattice points around them
gives their verdict; a cell whose corners agree is filled with their verdict. Last, it walks
the cells beside every verdict change until each change lies between two walked cells.

The boundary measures follow Daza, Wagemakers, Georgeot, Guery-Odelin & Sanjuan 2016 (Basin
entropy: a new tool to analyze uncertainty in dynamical systems, Sci. Rep. 6:31416) and
Attractors.jl (`basin_entropy`, `uncertainty_exponent`), and Grebogi, McDonald, Ott & Yorke
1983 (Final state sensitivity, Phys. Lett. A 99:415) for the uncertainty exponent.
"""

import math
import time
from typing import NamedTuple

import numpy as np

from btslip_jax.analysis.basin import sweep_states
from btslip_jax.analysis.stability import (
    TRUNK,
    Box,
    check_box,
    check_count,
    start_states,
)
from btslip_jax.constants import DEG, check_rule


class RefinedBasin(NamedTuple):
    """The result of `refine_basin`, per cell of the target grid: arrays [n_phi n_phid].

    phi: Float[n_phi] rad, phid: Float[n_phid] rad/s (the target grid's axes). stable: the
    verdicts (walked, or inferred from the lattice points around the cell: `refine_grid`).
    walked: Bool, the cells walked. cause: failure code (CAUSES) where walked, -1 elsewhere.
    boundary: Bool, cells whose verdict differs from a 4-neighbour's. area: stable area,
    deg x deg/s (cells x cell size, as `Basin.area`); fraction: stable share of the cells.
    walks: walks in all; levels: walks per level (coarse first, verification rounds last).
    meta: settings and timings.
    """

    phi: np.ndarray
    phid: np.ndarray
    stable: np.ndarray
    walked: np.ndarray
    cause: np.ndarray
    boundary: np.ndarray
    area: float
    fraction: float
    walks: int
    levels: tuple
    meta: dict


def _axis(rng, target, name):
    """A target axis over rng = (lo, hi): target cells (int) or a spacing (float)."""
    lo, hi = (float(v) for v in rng)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"{name} must be a finite (lo, hi) with lo < hi, got {rng!r}")
    if isinstance(target, int | np.integer) and not isinstance(target, bool):
        cells = int(target)
    elif isinstance(target, float) and target > 0:
        cells = int(round((hi - lo) / target)) + 1
    else:
        raise ValueError(f"target for {name} must be a cell count (int >= 2) or a spacing "
                         f"(float > 0), got {target!r}")
    if cells < 2:
        raise ValueError(f"target for {name} must give at least 2 cells, got {target!r}")
    return np.linspace(lo, hi, cells)


def _lattice(n, s):
    """Indices 0, s, 2s, ... of an axis of n cells, and its last cell."""
    return np.unique(np.r_[np.arange(0, n, s), n - 1])


def _dilate(mask):
    """mask | its 8-neighbours."""
    p = np.pad(mask, 1)
    h, w = mask.shape
    return np.any([p[i:i + h, j:j + w] for i in range(3) for j in range(3)], axis=0)


def _corners(cells):
    """Bool[h+1 w+1]: the corners of the lattice cells Bool[h w]."""
    out = np.zeros((cells.shape[0] + 1, cells.shape[1] + 1), bool)
    for di in (0, 1):
        for dj in (0, 1):
            out[di:cells.shape[0] + di, dj:cells.shape[1] + dj] |= cells
    return out


def _infer(stable, I, J, gi, gj):
    """Verdicts of new lattice points (gi, gj) from the old lattice I x J around them:
    (inferable: Bool[m], verdict: Bool[m]). A point on an old lattice line takes the verdict
    of that line's two old points beside it where they agree; the centre of an old cell, the
    verdict of a diagonal whose two corners agree (if both do, with the same verdict)."""
    ki, kj = np.searchsorted(I, gi), np.searchsorted(J, gj)
    on_i, on_j = np.isin(gi, I), np.isin(gj, J)
    i0, i1 = I[np.maximum(ki - 1, 0)], I[np.minimum(ki, len(I) - 1)]
    j0, j1 = J[np.maximum(kj - 1, 0)], J[np.minimum(kj, len(J) - 1)]
    # ends along the point's line: an old row (fixed i), an old column (fixed j), or the
    # two diagonals of the old cell whose centre it is
    row = (stable[gi, j0], stable[gi, j1])
    col = (stable[i0, gj], stable[i1, gj])
    d1, d2 = (stable[i0, j0], stable[i1, j1]), (stable[i0, j1], stable[i1, j0])
    agree1, agree2 = d1[0] == d1[1], d2[0] == d2[1]
    centre = ~on_i & ~on_j & (agree1 | agree2) & ~(agree1 & agree2 & (d1[0] != d2[0]))
    inferable = (on_i & ~on_j & (row[0] == row[1])) | (on_j & ~on_i & (col[0] == col[1])) | centre
    verdict = np.where(on_i, row[0], np.where(on_j, col[0], np.where(agree1, d1[0], d2[0])))
    return inferable, verdict


def refine_grid(classify, shape, *, coarse=(8, 8), margin=0):
    """Adaptive refinement of a grid of outcomes: (stable, walked, cause, levels).

    classify(ii, jj) -> (stable: Bool[m], cause: Int[m]) of the cells (ii, jj): Int[m] of a
    grid of `shape` cells, called once per level.

    1. The first level classifies a lattice of the grid: every s-th cell along each axis and
       the last, s the largest power of two that gives at least `coarse` lattice points.
    2. Each later level halves the lattice spacing inside every lattice cell whose corners
       disagree. A new lattice point takes the verdict of the old lattice line through it
       where that line's two old points beside it agree (`_infer`: its row, its column, or a
       diagonal of the old cell it centres), and is classified elsewhere. The lattice cells
       within `margin` cells of one whose corners disagree are refined too, and their new
       points all classified (none inferred): this finds a boundary that passes near the one
       seen but between lattice points, such as an island beside it. Every cell inside a
       lattice cell whose corners agree (and not refined) takes their verdict. Down to
       spacing 1.
    3. Verification: round by round, every cell not yet classified that has a 4-neighbour of
       another verdict is classified, until every change of verdict on the grid lies between
       two classified cells. A wrong inference next to the boundary is found here, and the
       boundary is followed from it.

    A region that no lattice cell's corners see (smaller than the first lattice's spacing,
    not touching a boundary that they see, nor within `margin` cells of one) is missed.
    stable: Bool[shape] (classified or inferred), walked: Bool[shape] (classified), cause:
    Int[shape] (-1 where not classified), levels: cells classified per level and per
    verification round.
    """
    c = [check_count(k, "coarse") for k in coarse]
    margin = check_count(margin + 1, "margin + 1") - 1
    stride = [1 << max(0, int(math.floor(math.log2(max(1, (n - 1) / max(1, k - 1))))))
              for n, k in zip(shape, c, strict=True)]
    stable = np.zeros(shape, bool)
    valued = np.zeros(shape, bool)  # the verdict is set: classified, inferred or filled
    walked = np.zeros(shape, bool)
    cause = np.full(shape, -1)
    levels = []

    def walk(ii, jj):
        levels.append(len(ii))
        if len(ii):
            stable[ii, jj], cause[ii, jj] = classify(ii, jj)
            walked[ii, jj] = valued[ii, jj] = True

    I, J = _lattice(shape[0], stride[0]), _lattice(shape[1], stride[1])
    walk(*(a.ravel() for a in np.meshgrid(I, J, indexing="ij")))
    active = np.ones((len(I) - 1, len(J) - 1), bool)
    while True:
        v = stable[np.ix_(I, J)]
        corners = np.stack([v[:-1, :-1], v[1:, :-1], v[:-1, 1:], v[1:, 1:]])
        disagree = active & (corners.min(0) != corners.max(0))
        refine = disagree
        for _ in range(margin):
            refine = _dilate(refine)
        refine &= active
        for a, b in zip(*np.nonzero(active & ~refine), strict=True):  # uniform: fill
            cell = (slice(I[a], I[a + 1] + 1), slice(J[b], J[b + 1] + 1))
            stable[cell] = np.where(valued[cell], stable[cell], v[a, b])
            valued[cell] = True
        if stride == [1, 1] or not refine.any():
            break
        stride = [max(1, s // 2) for s in stride]
        I2, J2 = _lattice(shape[0], stride[0]), _lattice(shape[1], stride[1])
        pa = np.searchsorted(I, I2[:-1], side="right") - 1  # parent cell of each new cell
        pb = np.searchsorted(J, J2[:-1], side="right") - 1
        active = refine[np.ix_(pa, pb)]
        corner = _corners(active)  # the lattice points of refined cells
        ring = _corners((refine & ~disagree)[np.ix_(pa, pb)])  # those classified regardless
        ii, jj = np.nonzero(corner)
        gi, gj, ring = I2[ii], J2[jj], ring[ii, jj]
        new = ~walked[gi, gj] & (ring | ~valued[gi, gj])
        gi, gj, ring = gi[new], gj[new], ring[new]
        inferable, verdict = _infer(stable, I, J, gi, gj)
        inferable &= ~ring
        stable[gi[inferable], gj[inferable]] = verdict[inferable]
        valued[gi[inferable], gj[inferable]] = True
        walk(gi[~inferable], gj[~inferable])
        I, J = I2, J2
    while (need := boundary_cells(stable) & ~walked).any():  # verification
        walk(*np.nonzero(need))
    return stable, walked, cause, tuple(levels)


def boundary_cells(stable):
    """Bool[H W]: the cells whose verdict differs from one of their 4-neighbours'."""
    out = np.zeros(stable.shape, bool)
    for axis in (0, 1):
        d = np.diff(stable.astype(np.int8), axis=axis) != 0
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        out[tuple(lo)] |= d
        out[tuple(hi)] |= d
    return out


def refine_basin(model, gait, phi_range, phid_range, *, coarse=(8, 8), target=(601, 611),
                 rule="settled", steps=50, margin=0, chunk_size=4096, progress=False
                 ) -> RefinedBasin:
    """The basin of `gait` (None: `find_gait(model)`) over the target grid of
    phi_range x phid_range (rad, rad/s; starts as `basin`), walking only near its boundary
    (`refine_grid`: coarse, margin; one engine call per level and verification round).

    target: (cells along phi, cells along phid) as ints (np.linspace over the ranges; the
    default is the fine grid, `constants.fine_grid`) or spacings (rad, rad/s) as floats.
    chunk_size: cells per engine call, fixed, so that one compilation serves every level.
    Returns a `RefinedBasin` (drawn by `app.figures.refined_basin_figure`).
    """
    from btslip_jax.analysis.gait import find_gait

    check_rule(rule)
    phi = _axis(phi_range, target[0], "phi_range")
    phid = _axis(phid_range, target[1], "phid_range")
    gait = find_gait(model) if gait is None else gait
    box = Box(TRUNK, np.array([phi[0], phid[0]]), np.array([phi[-1], phid[-1]]))
    t0 = time.perf_counter()

    def classify(ii, jj):
        S0 = start_states(model, gait, box, np.stack([phi[ii], phid[jj]], 1))
        out, _ = sweep_states(model, S0, steps, rule=rule, target_speed=gait.speed,
                              chunk_size=chunk_size, progress=progress)
        return out["stable"], out["cause"]

    stable, walked, cause, levels = refine_grid(classify, (len(phi), len(phid)),
                                                coarse=coarse, margin=margin)
    cell = float(np.mean(np.diff(phi))) / DEG * float(np.mean(np.diff(phid))) / DEG
    meta = {"coarse": list(coarse), "target": [len(phi), len(phid)], "margin": margin,
            "rule": rule, "steps": steps, "gait_S": np.asarray(gait.S).tolist(),
            "gait_speed": float(gait.speed), "wall_s": time.perf_counter() - t0}
    return RefinedBasin(phi, phid, stable, walked, cause, boundary_cells(stable),
                        float(stable.sum() * cell), float(stable.mean()), int(walked.sum()),
                        levels, meta)


class BasinEntropy(NamedTuple):
    """Basin entropy S_b and boundary basin entropy S_bb (nats) of a grid of outcomes over
    boxes of eps x eps cells: boxes in all, boundary_boxes (with more than one outcome)."""

    S_b: float
    S_bb: float
    boxes: int
    boundary_boxes: int
    eps: int


def basin_entropy(labels, eps=20) -> BasinEntropy:
    """Basin entropy of Daza et al. 2016 (Sci. Rep. 6:31416; Attractors.jl `basin_entropy`).

    labels: Int[H W] the outcome of every cell of a basin grid (two outcomes: stable / falls,
    e.g. `Basin.stable`; or one per failure cause: `np.where(b.stable, -1, b.cause)`). The
    grid is covered by the N complete, non-overlapping boxes of eps x eps cells (cells past
    the last complete box are left out); in box i, with p_ij the share of its cells with
    outcome j, S_i = -sum_j p_ij log p_ij. S_b = sum_i S_i / N; S_bb = sum_i S_i / N_b over
    the N_b boxes with more than one outcome (0 if none). With N_A outcomes S_i <= log N_A;
    S_bb > log 2 (possible from three outcomes on) is a sufficient condition for a fractal
    boundary (Daza et al.'s log 2 criterion).
    """
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be a 2-D grid, got shape {labels.shape}")
    eps = check_count(eps, "eps")
    h, w = labels.shape[0] // eps, labels.shape[1] // eps
    if h == 0 or w == 0:
        raise ValueError(f"eps must be at most the grid's shorter side {min(labels.shape)}, "
                         f"got {eps}")
    boxes = labels[:h * eps, :w * eps].reshape(h, eps, w, eps)
    S = np.zeros((h, w))
    for v in np.unique(boxes):
        p = np.mean(boxes == v, axis=(1, 3))
        S -= np.where(p > 0, p * np.log(np.where(p > 0, p, 1)), 0)
    edge = S > 0
    return BasinEntropy(float(S.mean()), float(S[edge].mean()) if edge.any() else 0.0,
                        int(S.size), int(edge.sum()), eps)


class UncertaintyExponent(NamedTuple):
    """The result of `uncertainty_exponent`: eps: Float[k] (box-scaled units); f: Float[k]
    the uncertain fractions; alpha: the fitted exponent of f ~ eps^alpha (alpha = D - D_0,
    D the dimension of the box, D_0 the box-counting dimension of the boundary); n base
    starts, seed, walks; meta."""

    eps: np.ndarray
    f: np.ndarray
    alpha: float
    n: int
    seed: int
    walks: int
    meta: dict


def uncertain_fraction(classify, x, eps, directions):
    """Grebogi et al.'s uncertain fraction f(eps): the share of points x: Float[n d] whose
    outcome changes at x + eps u or x - eps u (u = directions: Float[n d], unit vectors), for
    each eps: Float[k]. classify: Float[m d] -> Int[m] (or Bool[m]) outcomes, called once on
    all n (1 + 2k) points (one batch). Returns Float[k]."""
    x, u = np.asarray(x, float), np.asarray(directions, float)
    eps = np.atleast_1d(np.asarray(eps, float))
    pts = np.concatenate([x] + [x + s * e * u for e in eps for s in (1, -1)])
    c = np.asarray(classify(pts)).reshape(1 + 2 * len(eps), len(x))
    moved = c[1:].reshape(len(eps), 2, len(x)) != c[0]
    return moved.any(axis=1).mean(axis=1)


def fit_exponent(eps, f):
    """The least-squares slope alpha of log f against log eps over the eps with f > 0
    (f ~ eps^alpha); NaN with fewer than two such points."""
    eps, f = np.asarray(eps, float), np.asarray(f, float)
    ok = f > 0
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(eps[ok]), np.log(f[ok]), 1)[0])


def uncertainty_exponent(model, gait, box, n, eps=(1e-3, 3e-3, 1e-2, 3e-2, 1e-1), *, seed=0,
                         rule="settled", steps=50, chunk_size=None, progress=False
                         ) -> UncertaintyExponent:
    """The uncertainty exponent of the basin of `gait` (None: `find_gait`) in `box`
    (`check_box`, e.g. the paper's (phi, phid) box), from batched walks (Grebogi et al. 1983).

    n base starts are drawn uniformly in the box scaled to the unit cube (numpy's
    Generator(seed)), each with a random unit direction u in those scaled coordinates (each
    coordinate divided by its box width); a start is uncertain at eps if the verdict (stable
    by `rule`, `steps` steps) at x + eps u or x - eps u differs from x's
    (`uncertain_fraction`; points pushed past the box are walked as they are). All
    n (1 + 2k) walks go in one `sweep_states` call. alpha is fitted by `fit_exponent`: about 1
    for a smooth boundary in 2-D, less for a fractal one. Returns an `UncertaintyExponent`.
    """
    from btslip_jax.analysis.gait import find_gait

    check_rule(rule)
    box, n = check_box(box), check_count(n)
    eps = np.atleast_1d(np.asarray(eps, float))
    if eps.ndim != 1 or not np.all(np.isfinite(eps) & (eps > 0)):
        raise ValueError(f"eps must be positive finite numbers, got {eps!r}")
    gait = find_gait(model) if gait is None else gait
    rng = np.random.default_rng(seed)
    x = rng.random((n, len(box.names)))
    u = rng.standard_normal(x.shape)
    u /= np.linalg.norm(u, axis=1, keepdims=True)

    def classify(pts):
        S0 = start_states(model, gait, box, box.lo + pts * (box.hi - box.lo))
        out, _ = sweep_states(model, S0, steps, rule=rule, target_speed=gait.speed,
                              chunk_size=chunk_size, progress=progress)
        return out["stable"]

    f = uncertain_fraction(classify, x, eps, u)
    meta = {"box": {k: [float(a), float(b)] for k, a, b in zip(*box, strict=True)},
            "rule": rule, "steps": steps, "gait_S": np.asarray(gait.S).tolist()}
    return UncertaintyExponent(eps, f, fit_exponent(eps, f), n, seed, n * (1 + 2 * len(eps)),
                               meta)
