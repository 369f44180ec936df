"""Basin stability: the Monte Carlo fraction of perturbed starts that walk stably, with its
error bars (Menck, Heitzig, Marwan & Kurths 2013, Nature Physics 9:89; bSTAB, pyBasin), and
the same over a grid of two model parameters in one compilation.

A start is drawn uniformly from a box of the section state: of the paper's trunk
perturbation (phi, phid; the start is the gait's section state S* with the trunk rotated about
the hip to phi and its rate set to phid, `rotate_trunk`, as in Fig. 8) or of any of the five
section components (xd, y, yd, phi, phid; the others held at S*), or of any coordinates a
user's `sampler` maps to start states. Each start walks `steps` steps in the batched engine
(`sweep_states`) and is stable by `rule` (constants.RULES) with the gait's speed as target.
"""

import math
from collections.abc import Callable, Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.basin import sweep_states
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.constants import check_rule
from btslip_jax.mechanics.model import model_meta
from btslip_jax.simulation.progress import emit

SECTION = ("xd", "y", "yd", "phi", "phid")
"""The section state's components (m/s, m, m/s, rad, rad/s), the names of a five-box."""

TRUNK = ("phi", "phid")
"""The paper's perturbation (Fig. 8): the trunk rotated about the hip, and its rate."""

WIDTH_METHODS = ("wilson", "normal")


class Box(NamedTuple):
    """An axis-aligned box: names: the d coordinates; lo, hi: Float[d] (SI units, rad)."""

    names: tuple
    lo: np.ndarray
    hi: np.ndarray

    @property
    def trunk(self) -> bool:
        """Whether the box perturbs the trunk only (starts by `rotate_trunk`)."""
        return set(self.names) <= set(TRUNK)


class BasinStability(NamedTuple):
    """The result of `basin_stability`.

    fraction: S, the share of stable starts. stderr: sqrt(S (1 - S) / n). interval: the
    Wilson 95 % interval (lo, hi) of S (`wilson_interval`). n, seed, box (`Box`), rule, steps:
    as called. stable: Bool[n] the per-start verdicts; cause: Int[n] failure codes (CAUSES);
    n_steps: Int[n] steps walked; samples: Float[n d] the uniform draws in box coordinates;
    starts: Float[n 5] the section states walked. meta: model, gait, sweep info.
    """

    fraction: float
    stderr: float
    interval: tuple
    n: int
    seed: int
    box: Box
    rule: str
    steps: int
    stable: np.ndarray
    cause: np.ndarray
    n_steps: np.ndarray
    samples: np.ndarray
    starts: np.ndarray
    meta: dict


def check_box(box, free_names=False) -> Box:
    """`box` as a `Box`. box: a dict {name: (lo, hi)} or an array Float[d 2] of (lo, hi)
    rows. Without `free_names` (the default sampler) a dict's names are TRUNK or SECTION
    components, and an array has 2 rows (phi, phid) or 5 (SECTION); with them (a user's
    sampler) any names (array rows: u0, u1, ...). ValueError unless every lo < hi, finite."""
    if isinstance(box, Box):
        return box
    if isinstance(box, Mapping):
        names = tuple(box)
        rows = [box[k] for k in names]
        if not free_names and not set(names) <= set(SECTION):
            raise ValueError(f"box names must be among {SECTION}, got {names}")
    else:
        rows = np.asarray(box, float)
        if rows.ndim != 2 or rows.shape[1] != 2 or (
                not free_names and rows.shape[0] not in (2, 5)):
            allowed = "(d, 2)" if free_names else "(2, 2) (phi, phid) or (5, 2) (SECTION)"
            raise ValueError(f"box must be a dict of (lo, hi) or an array of shape {allowed}, "
                             f"got shape {rows.shape}")
        names = (tuple(f"u{i}" for i in range(len(rows))) if free_names else
                 TRUNK if len(rows) == 2 else SECTION)
    rows = np.asarray(rows, float)
    if rows.ndim != 2 or rows.shape != (len(names), 2) or len(names) == 0:
        raise ValueError(f"box must give (lo, hi) for at least one coordinate, got {box!r}")
    lo, hi = rows[:, 0], rows[:, 1]
    if not (np.all(np.isfinite(rows)) and np.all(lo < hi)):
        given = dict(zip(names, rows.tolist(), strict=True))
        raise ValueError(f"box must be finite with lo < hi for every coordinate (an empty or "
                         f"inverted box has none), got {given}")
    return Box(names, lo, hi)


def check_count(n, name="n"):
    """n as an int; ValueError unless an integer >= 1."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {n!r}")
    return int(n)


def draw(box: Box, n, seed) -> np.ndarray:
    """Float[n d]: n points uniform in `box` from numpy's Generator(seed). The first m of n
    draws are the m draws of the same seed (row-major), so a larger n extends a smaller one."""
    u = np.random.default_rng(seed).random((n, len(box.names)))
    return box.lo + u * (box.hi - box.lo)


def start_states(model, gait, box: Box, x) -> np.ndarray:
    """Section states Float[n 5] of points x: Float[n d] of `box`: for a trunk box, the gait's
    S* with the trunk rotated to phi and its rate set to phid (`rotate_trunk`; a coordinate the
    box omits keeps S*'s value); otherwise S* with the box's components replaced."""
    S = np.asarray(gait.S, float)
    x = np.asarray(x, float)
    full = np.tile(S, (len(x), 1))
    for k, name in enumerate(box.names):
        full[:, SECTION.index(name)] = x[:, k]
    if not box.trunk:
        return full
    return np.asarray(jax.vmap(lambda a, b: rotate_trunk(model, jnp.asarray(S), a, b))(
        full[:, 3], full[:, 4]))


def wilson_interval(k, n, z=1.96):
    """The Wilson score interval (Wilson 1927) of a binomial proportion: k successes of n
    trials, z the normal quantile (1.96: 95 %). Pure numpy, broadcasts; returns (lo, hi)."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    p = k / n
    d = 1 + z**2 / n
    mid = (p + z**2 / (2 * n)) / d
    half = z / d * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    return np.clip(mid - half, 0, 1), np.clip(mid + half, 0, 1)


def samples_for_width(width, p=0.5, z=1.96, method="wilson") -> int:
    """The smallest sample count n whose interval for a fraction p is at most `width` wide
    (hi - lo). method "wilson": the Wilson interval (`wilson_interval`) at k = p n (found by
    bisection on n; its width decreases with n); "normal": the normal approximation
    2 z sqrt(p (1 - p) / n) <= width, n = ceil(4 z^2 p (1 - p) / width^2) (at least 1; at p = 0
    or 1 it is 1, since that interval has width 0: use Wilson there). p = 0.5 is the worst
    case. ValueError unless 0 < width <= 1, 0 <= p <= 1, z > 0 and method in WIDTH_METHODS."""
    for name, v, ok in (("width", width, lambda v: 0 < v <= 1), ("p", p, lambda v: 0 <= v <= 1),
                        ("z", z, lambda v: v > 0)):
        if not (isinstance(v, int | float | np.floating) and ok(float(v))):  # NaN fails
            raise ValueError(f"{name} must be a number in the allowed range (width: (0, 1], "
                             f"p: [0, 1], z: > 0), got {v!r}")
    if method not in WIDTH_METHODS:
        raise ValueError(f"method must be one of {WIDTH_METHODS}, got {method!r}")
    normal = max(1, math.ceil(4 * z**2 * p * (1 - p) / width**2))
    if method == "normal":
        return normal

    def wide(n):
        lo, hi = wilson_interval(p * n, n, z)
        return hi - lo > width

    lo, hi = 0, normal
    while wide(hi):
        lo, hi = hi, 2 * hi
    while hi - lo > 1:  # wide(lo) (or lo = 0), not wide(hi)
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if wide(mid) else (lo, mid)
    return hi


def summarize(stable, cause, n_steps, samples, starts, box, seed, rule, steps, meta):
    """A `BasinStability` of per-start verdicts stable: Bool[n] (and what they came from)."""
    stable = np.asarray(stable, bool)
    n = len(stable)
    S = float(stable.mean())
    lo, hi = wilson_interval(stable.sum(), n)
    return BasinStability(S, math.sqrt(S * (1 - S) / n), (float(lo), float(hi)), n, seed, box,
                          rule, steps, stable, np.asarray(cause), np.asarray(n_steps),
                          np.asarray(samples), np.asarray(starts), meta)


def _prepare(box, n, rule, sampler):
    check_rule(rule)
    if sampler is not None and not callable(sampler):
        raise ValueError(f"sampler must be None or a function Float[n d] -> Float[n 5], got "
                         f"{sampler!r}")
    return check_box(box, free_names=sampler is not None), check_count(n)


def _starts(model, gait, box, x, sampler):
    S0 = start_states(model, gait, box, x) if sampler is None else np.asarray(sampler(x), float)
    if S0.shape != (len(x), 5):
        raise ValueError(f"sampler must return start states of shape ({len(x)}, 5), got "
                         f"{S0.shape}")
    return S0


def basin_stability(model, gait, box, n, *, seed=0, rule="settled", steps=50,
                    sampler: Callable | None = None, chunk_size=None, checkpoint=None,
                    progress=False) -> BasinStability:
    """Basin stability of `gait` (a `Gait`, or anything with S and speed; None: `find_gait`):
    the fraction of n starts, drawn uniformly from `box` (`check_box`; rad, rad/s, SI) by
    numpy's Generator(seed), whose `steps`-step walk is stable by `rule`.

    sampler: None (starts by `start_states`: the paper's trunk perturbation for a (phi, phid)
    box) or a function mapping the draws x: Float[n d] (uniform in `box`, whose names are then
    free) to start states Float[n 5]. chunk_size, checkpoint, progress: as `sweep_states` (a
    checkpointed call stopped and started again resumes). Returns a `BasinStability`, with
    the Wilson 95 % interval and the standard error sqrt(S (1 - S) / n).
    """
    from btslip_jax.analysis.gait import find_gait

    box, n = _prepare(box, n, rule, sampler)
    gait = find_gait(model) if gait is None else gait
    x = draw(box, n, seed)
    S0 = _starts(model, gait, box, x, sampler)
    meta = {"box": {k: [float(a), float(b)] for k, a, b in zip(*box, strict=True)},
            "seed": seed, "n": n, "rule": rule, "steps": steps,
            "gait_S": np.asarray(gait.S).tolist(), "gait_speed": float(gait.speed)}
    out, info = sweep_states(model, S0, steps, rule=rule, target_speed=gait.speed,
                             chunk_size=chunk_size, checkpoint=checkpoint, progress=progress,
                             meta=meta)
    meta = {**meta, "model": model_meta(model),
            "sweep": {k: v for k, v in info.items() if isinstance(v, int | float | str | dict)}}
    return summarize(out["stable"], out["cause"], out["steps"], x, S0, box, seed, rule, steps,
                     meta)


class StabilityGrid(NamedTuple):
    """The result of `basin_stability_grid` over values[0] x values[1] of params.

    params: the two parameter names; values: (Float[a], Float[b]). fraction, stderr, lo, hi:
    Float[a b] (S, its standard error, its Wilson 95 % interval). n, seed: per point.
    points: [a][b] BasinStability of each point (None where it has no gait; else equal to a
    separate `basin_stability` call with the point's model and gait and the same seed).
    meta: per point compile and run times.
    """

    params: tuple
    values: tuple
    fraction: np.ndarray
    stderr: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n: int
    seed: int
    points: list
    meta: dict


def basin_stability_grid(model, gaits, params, values, box, n, *, seed=0, rule="settled",
                         steps=50, sampler=None, chunk_size=None, progress=False
                         ) -> StabilityGrid:
    """`basin_stability` at every point of a grid of two parameters of `model`
    (`parameters(model)` names, set by `replace`): values = (Float[a], Float[b]).

    gaits: a function model -> Gait called per point (e.g. `find_gait`, or a lambda seeding
    it: each point has its own gait and the starts are relative to it), or an [a][b] nested
    sequence of gaits; a point whose gait is None (none found) is left out (NaN, its point
    None). Every point walks the same draws (seed) through the same compiled engine
    (the parameters are traced arrays of `make_params`; one compilation for the grid), one
    engine call per point (the engine shares one model per call). chunk_size: default the
    chunk of n cells (`chunk_for`), the same for every point. progress: as `sweep_states`'s,
    and one event per point (its S and interval). Returns a `StabilityGrid`.
    """
    from btslip_jax.mechanics.model import replace
    from btslip_jax.simulation.engine import chunk_for

    if len(params) != 2 or len(values) != 2:
        raise ValueError(f"params and values must name and give two parameters, got "
                         f"{params!r}, {len(values)} value lists")
    box, n = _prepare(box, n, rule, sampler)
    va, vb = (np.atleast_1d(np.asarray(v, float)) for v in values)
    chunk = chunk_for(n) if chunk_size is None else chunk_size
    points, times, total = [], [], va.size * vb.size
    for i, a in enumerate(va):
        row = []
        for j, b in enumerate(vb):
            m = replace(model, **{params[0]: float(a), params[1]: float(b)})
            g = gaits(m) if callable(gaits) else gaits[i][j]
            r = None if g is None else basin_stability(
                m, g, box, n, seed=seed, rule=rule, steps=steps, sampler=sampler,
                chunk_size=chunk, progress=progress)
            row.append(r)
            k = i * len(vb) + j + 1
            emit(progress, {"label": "stability grid", "done": k, "total": total,
                            "unit": "points",
                            "line": f"[stability grid] point {k}/{total}: "
                                    f"{params[0]} = {a:.4g}, {params[1]} = {b:.4g}: " + (
                                        "no gait" if r is None else
                                        f"S = {r.fraction:.3f} [{r.interval[0]:.3f}, "
                                        f"{r.interval[1]:.3f}]")})
            if r is not None:
                times.append({"point": [float(a), float(b)],
                              "compile_s": r.meta["sweep"]["compile_s"],
                              "run_s": r.meta["sweep"]["run_s"]})
        points.append(row)
    grid = lambda f: np.array([[math.nan if r is None else f(r) for r in row]  # noqa: E731
                               for row in points])
    return StabilityGrid(tuple(params), (va, vb), grid(lambda r: r.fraction),
                         grid(lambda r: r.stderr), grid(lambda r: r.interval[0]),
                         grid(lambda r: r.interval[1]), n, seed, points,
                         {"points": times, "rule": rule, "steps": steps, "chunk_size": chunk})
