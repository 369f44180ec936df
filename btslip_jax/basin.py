"""Basins of attraction (paper §3.4, Fig. 8): many walks in one vectorized, chunked sweep."""

import math
import platform
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.gait import find_gait
from btslip_jax.perturb import rotate_trunk
from btslip_jax.sweep import sweep
from btslip_jax.walk import walk

DEG = math.pi / 180.0


def paper_grid():
    """The paper's grid (MODEL.md): phi 60..120 deg by 1 deg (61), phid -200..150 deg/s by
    0.1 rad/s (62). Returns (phi: Float[61], phid: Float[62]) in rad and rad/s."""
    phi = np.arange(60, 121) * DEG
    phid = -200 * DEG + 0.1 * np.arange(62)
    return phi, phid


GRIDS = {
    "paper": paper_grid,
    "coarse": lambda: (np.arange(60, 121, 4) * DEG, -200 * DEG + 0.3 * np.arange(21)),
    "fine": lambda: (np.linspace(60, 120, 601) * DEG, np.linspace(-200, 150, 611) * DEG),
}


class Basin(NamedTuple):
    """Per-cell results on a (phi, phid) grid, arrays of shape (n_phi, n_phid).

    phi rad, phid rad/s; stable bool; steps: steps survived; cause: failure code (CAUSES);
    final_speed m/s; area: stable area in deg x deg/s (cells x cell size); fraction: stable
    share of the cells; meta: parameters, grid, versions, timings.
    """

    phi: np.ndarray
    phid: np.ndarray
    stable: np.ndarray
    steps: np.ndarray
    cause: np.ndarray
    final_speed: np.ndarray
    area: float
    fraction: float
    meta: dict


def walk_cells(model, S0, clock, steps, target_speed=None):
    """Walk every row of S0: Float[B 5] (clocks Float[B], s) `steps` steps in one vmapped
    call. Returns a dict of [B] arrays: steps done, cause, final state S and clock, and the
    mid-stance speeds Float[B steps+1]."""

    def one(S, c):
        w = walk(model, S, steps, rule="survive", target_speed=target_speed, clock=c)
        return {"steps": w.n_steps, "cause": w.cause, "S": w.S[-1], "clock": w.clock,
                "speeds": w.S[:, 0]}

    return jax.vmap(one)(S0, clock)


STAGE = 5
"""Walks run in stages of 5 steps, and only the lanes still walking go on to the next stage:
a vmapped solve costs every lane as much as its slowest one, so dropping the (many) early
falls saves work. All stages share one compiled function (same stage length, same chunk)."""

CHUNK = 256
"""Default cells per chunk, lowered only where memory is short (btslip_jax.sweep's rule with a
1 MiB-per-cell bound; a walk needs far less). Above ~16 lanes the cost per lane and solver
step is flat on CPU, and a smaller batch loses less to its slowest lane."""


def default_chunk(n_cells):
    """min(CHUNK, the memory rule of btslip_jax.sweep), a multiple of the device count."""
    from btslip_jax.sweep import (
        FALLBACK_BYTES_PER_CELL,
        available_bytes_per_device,
        choose_chunk_size,
    )

    devices = jax.devices()
    bound = choose_chunk_size(n_cells, len(devices), FALLBACK_BYTES_PER_CELL,
                              available_bytes_per_device(devices))
    return max(len(devices), min(CHUNK - CHUNK % len(devices), bound))


def model_meta(model):
    """JSON-able description of a model: its name, static settings and every numeric leaf."""
    leaves = jax.tree_util.tree_leaves_with_path(model)
    params = {jax.tree_util.keystr(k): np.asarray(v).tolist() for k, v in leaves}
    return {"name": model.name, "rtol": model.rtol, "atol": model.atol,
            "max_phase_time": model.max_phase_time, "params": params}


def sweep_states(model, S0, steps=50, *, rule="settled", target_speed=None, chunk_size=None,
                 checkpoint=None, progress=True, meta=None, stage=STAGE, band=0.05,
                 window=10):
    """Walk a batch of section states S0: Float[N 5] (perturbations in any direction) in
    memory-bounded, sharded, resumable chunks (btslip_jax.sweep), in stages of `stage` steps
    with the fallen lanes dropped between stages (chunk_size: default `default_chunk`).
    Returns (dict of np arrays [N]: stable, steps, cause,
    final_speed; list of the stages' sweep infos)."""
    from pathlib import Path

    from btslip_jax.step import default_clock
    from btslip_jax.walk import is_stable

    S0 = np.asarray(S0, float)
    if S0.ndim != 2 or S0.shape[1] != 5 or not np.all(np.isfinite(S0)):
        raise ValueError(f"S0 must be a finite array of shape (N, 5), got {S0.shape}")
    target = model.speed if target_speed is None else float(target_speed)
    n = len(S0)
    cuts = list(range(stage, steps, stage)) + [steps]
    chunk = default_chunk(n) if chunk_size is None else int(chunk_size)
    fns = {}  # one compiled function per stage length (normally one)
    S, clock = S0, np.full(n, float(default_clock(model)))
    done, cause = np.zeros(n, int), np.zeros(n, int)
    speeds = np.zeros((n, steps + 1))
    speeds[:, 0] = S0[:, 0]
    lanes, start, infos = np.arange(n), 0, []
    base = {**(meta or {}), "model": model_meta(model), "target_speed": target}
    for i, stop in enumerate(cuts):
        k = stop - start
        if len(lanes) == 0:
            break
        fn = fns.setdefault(k, jax.jit(lambda x, k=k: walk_cells(model, x[0], x[1], k, target)))
        ck = None if checkpoint is None else str(Path(checkpoint) / f"stage{i}")
        out, info = sweep(fn, (S[lanes], clock[lanes]), chunk_size=chunk, checkpoint=ck,
                          meta={**base, "stage": [start, stop]}, progress=progress,
                          label=f"{model.name} steps {start}-{stop}, {len(lanes)} walks")
        infos.append(info)
        done[lanes] += out["steps"]
        cause[lanes] = out["cause"]
        speeds[lanes, start + 1: stop + 1] = out["speeds"][:, 1:]
        S, clock = S.copy(), clock.copy()
        S[lanes], clock[lanes] = out["S"], out["clock"]
        lanes = lanes[out["steps"] == k]
        start = stop
    for j in range(1, steps + 1):  # a fallen walk keeps its last speed, as `walk` does
        speeds[:, j] = np.where(done >= j, speeds[:, j], speeds[:, j - 1])
    stable = np.asarray(jax.vmap(lambda v, d: is_stable(v, d, steps, rule, target, band,
                                                        window))(speeds, done))
    return {"stable": stable, "steps": done, "cause": cause, "final_speed": S[:, 0]}, infos


def basin(model, phi=None, phid=None, steps=50, *, gait=None, rule="settled", chunk_size=None,
          checkpoint=None, progress=True):
    """Basin of attraction over the grid phi x phid (rad, rad/s; default the paper's).

    Each cell starts at the model's mid-stance fixed point with the trunk rotated about the hip
    to phi and its rate set to phid (MODEL.md), and is stable if the `steps`-step walk is
    stable by `rule` with the gait's speed as target.
    """
    dphi, dphid = paper_grid()
    phi = dphi if phi is None else np.atleast_1d(np.asarray(phi, float))
    phid = dphid if phid is None else np.atleast_1d(np.asarray(phid, float))
    gait = find_gait(model) if gait is None else gait
    P, PD = np.meshgrid(phi, phid, indexing="ij")
    S0 = np.asarray(jax.vmap(lambda a, b: rotate_trunk(model, jnp.asarray(gait.S), a, b))(
        P.ravel(), PD.ravel()))
    t0 = time.perf_counter()
    out, info = sweep_states(
        model, S0, steps, rule=rule, target_speed=gait.speed, chunk_size=chunk_size,
        checkpoint=checkpoint, progress=progress,
        meta={"phi": phi.tolist(), "phid": phid.tolist(), "gait_S": np.asarray(gait.S).tolist()})
    shape = P.shape
    stable = out["stable"].reshape(shape)
    cell = _step(phi) / DEG * _step(phid) / DEG
    meta = {
        "model": model_meta(model), "steps": steps, "rule": rule, "gait_S": gait.S.tolist(),
        "gait_speed": gait.speed, "phi_deg": (phi / DEG).tolist(),
        "phid_deg_s": (phid / DEG).tolist(), "wall_s": time.perf_counter() - t0,
        "sweep": [{k: v for k, v in i.items() if isinstance(v, int | float | str)} for i in info],
        "versions": versions(),
    }
    return Basin(phi=phi, phid=phid, stable=stable, steps=out["steps"].reshape(shape),
                 cause=out["cause"].reshape(shape),
                 final_speed=out["final_speed"].reshape(shape),
                 area=float(stable.sum() * cell), fraction=float(stable.mean()), meta=meta)


def _step(x):
    return float(np.mean(np.diff(x))) if len(x) > 1 else 1.0 * DEG


def versions():
    """Versions of the numerical stack and the machine, for saved results."""
    import diffrax
    import equinox

    return {"jax": jax.__version__, "diffrax": diffrax.__version__,
            "equinox": equinox.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "machine": platform.platform(),
            "processor": platform.processor(), "devices": [str(d) for d in jax.devices()]}


def save_basin(b: Basin, path):
    """Save a Basin as PATH.npz (arrays) and PATH.json (area, fraction, meta)."""
    import json
    from pathlib import Path

    path = Path(path).with_suffix("")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path.with_suffix(".npz"), phi=b.phi, phid=b.phid, stable=b.stable, steps=b.steps,
             cause=b.cause, final_speed=b.final_speed)
    summary = {"area_deg2_s": b.area, "stable_fraction": b.fraction, **b.meta}
    path.with_suffix(".json").write_text(json.dumps(summary, indent=1))
    return path


def load_basin(path) -> Basin:
    """Inverse of save_basin."""
    import json
    from pathlib import Path

    path = Path(path).with_suffix("")
    a = np.load(path.with_suffix(".npz"))
    s = json.loads(path.with_suffix(".json").read_text())
    meta = {k: v for k, v in s.items() if k not in ("area_deg2_s", "stable_fraction")}
    return Basin(phi=a["phi"], phid=a["phid"], stable=a["stable"], steps=a["steps"],
                 cause=a["cause"], final_speed=a["final_speed"], area=s["area_deg2_s"],
                 fraction=s["stable_fraction"], meta=meta)
