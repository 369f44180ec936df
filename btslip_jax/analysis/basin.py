"""Basins of attraction (paper §3.4, Fig. 8): many walks in one vectorized, chunked sweep."""

import platform
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.gait import find_gait
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.constants import DEG, GRIDS, paper_grid  # noqa: F401 (GRIDS re-exported)
from btslip_jax.mechanics.model import model_meta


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


def sweep_states(model, S0, steps=50, *, rule="settled", target_speed=None, chunk_size=None,
                 checkpoint=None, progress=True, meta=None, band=0.05, window=10, **engine):
    """Walk from every row of S0: Float[N 5] (section states, perturbations in any direction)
    with the batched engine, in resumable chunks sharded over all devices
    (`btslip_jax.simulation.engine.walk_cells`, which takes the same arguments; engine: lanes,
    event_slots, refill_slots, load_slots, tail_lanes). Returns (dict of np arrays [N]: stable,
    steps, cause, final_speed, and S: Float[N 5] the last section states; the sweep's info
    dict, with the engine's work counters summed over the cells)."""
    from btslip_jax.simulation.engine import walk_cells

    cells, info = walk_cells(model, S0, steps=steps, rule=rule, target_speed=target_speed,
                             band=band, window=window, chunk_size=chunk_size,
                             checkpoint=checkpoint, progress=progress, meta=meta, **engine)
    info["engine"] = {"trials": int(cells.trials.sum()), "accepted": int(cells.accepted.sum()),
                      "waits": int(cells.waits.sum()), "walking_steps": int(cells.steps.sum())}
    return {"stable": cells.stable, "steps": cells.steps, "cause": cells.cause,
            "final_speed": cells.S[:, 0], "S": cells.S}, info


def basin(model, phi=None, phid=None, steps=50, *, gait=None, rule="settled", chunk_size=None,
          checkpoint=None, progress=True):
    """Basin of attraction over the grid phi x phid (rad, rad/s; default the paper's).

    Each cell starts at the model's mid-stance fixed point with the trunk rotated about the hip
    to phi and its rate set to phid (docs/conventions.md), and is stable if the `steps`-step walk is
    stable by `rule` with the gait's speed as target.
    """
    dphi, dphid = paper_grid()
    phi = dphi if phi is None else np.atleast_1d(np.asarray(phi, float))
    phid = dphid if phid is None else np.atleast_1d(np.asarray(phid, float))
    gait = find_gait(model) if gait is None else gait
    P, PD = np.meshgrid(phi, phid, indexing="ij")
    S0 = np.asarray(jax.vmap(lambda a, b: rotate_trunk(model, jnp.asarray(gait.S), a, b))(
        P.ravel(), PD.ravel()))
    order = nearest_first(P.ravel(), PD.ravel(), gait.S[3])
    t0 = time.perf_counter()
    walked, info = sweep_states(
        model, S0[order], steps, rule=rule, target_speed=gait.speed, chunk_size=chunk_size,
        checkpoint=checkpoint, progress=progress,
        meta={"phi": phi.tolist(), "phid": phid.tolist(), "gait_S": np.asarray(gait.S).tolist(),
              "order": "nearest_first"})
    back = np.argsort(order)  # walked[back]: grid order
    out = {k: v[back] for k, v in walked.items()}
    info = [info]
    shape = P.shape
    stable = out["stable"].reshape(shape)
    cell = _step(phi) / DEG * _step(phid) / DEG
    meta = {
        "model": model_meta(model), "steps": steps, "rule": rule, "gait_S": gait.S.tolist(),
        "gait_speed": gait.speed, "phi_deg": (phi / DEG).tolist(),
        "phid_deg_s": (phid / DEG).tolist(), "wall_s": time.perf_counter() - t0,
        "sweep": [{k: v for k, v in i.items() if isinstance(v, int | float | str | dict)}
                  for i in info],
        "versions": versions(),
    }
    return Basin(phi=phi, phid=phid, stable=stable, steps=out["steps"].reshape(shape),
                 cause=out["cause"].reshape(shape),
                 final_speed=out["final_speed"].reshape(shape),
                 area=float(stable.sum() * cell), fraction=float(stable.mean()), meta=meta)


def nearest_first(phi, phid, phi_star):
    """Int[N]: the cells (phi, phid: Float[N], rad, rad/s) in the order the engine walks them,
    nearest to the gait's (phi_star, 0) first, in units of the grid's extent. The cells near
    the gait walk longest; started first, they do not finish while the queue's other lanes
    idle at the end of the sweep (FMCH's anchor sweep, one core: 0.81 s against 0.85 s in
    grid order, 4 alternated runs each). Each walk depends on its own start only, so the
    order changes no result."""
    d = np.hypot((phi - phi_star) / max(np.ptp(phi), 1e-12), phid / max(np.ptp(phid), 1e-12))
    return np.argsort(d, kind="stable")


def _step(x):
    return float(np.mean(np.diff(x))) if len(x) > 1 else 1.0 * DEG


def versions():
    """Versions of the numerical stack and the machine, for saved results."""
    import diffrax
    import equinox

    from btslip_jax import __version__

    return {"btslip_jax": __version__, "jax": jax.__version__, "diffrax": diffrax.__version__,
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
