"""nmF: readings of §2.1.2 for the front leg of a double support, and the speed mode (issue 13,
item 6).

§2.1.2 gives the muscle lengths (eq. 2.10) and the hip angle (eq. 2.11) "for the single
support or the rear leg in the double support" and adds "considering the position of the foot
contact, similar formulation can be found for the front leg". Three readings
(`NMF.front`, btslip_jax/mechanics/controllers/nmf.py):
- same (package default): eqs. 2.10-2.11 with the front leg's own foot, its quadrant taken
  from the foot's position (the hip angle is continuous through touchdown);
- arctan: eq. 2.11's tan^-1(y_h / x_h) taken literally: for a foot ahead of the hip it is pi
  away from the quadrant-correct angle, and the front leg's muscles sit far off their
  force-length curve (they pull almost nothing while the leg leads);
- mirrored: the front leg is the mirror image of a rear leg about the trunk axis (hip angle
  2 pi - phi_h, its rate and the torque negated).
For each: a 50-step walk from the default gait's state, the free-speed gait (Newton from the
default nmF gait, speed an outcome) and the gait with g_HAM re-solved for 1 m/s, with their
multipliers. Newton's bound is 1e-7 on max |P(S) - S| (the package's default, 0.05 rtol =
5e-10, is below the integration noise of the mirrored gait, whose Newton stalls at 3.8e-8 at
rtol 1e-8). A gait with every multiplier inside the unit circle is solved again at rtol
1e-10 (residual and multipliers) and walked 50 steps after a push (-5 deg, -20 deg/s).
Question: does any faithful reading bring the leading multiplier (the speed mode, 1.021 in
the package's reading) below 1?

Run: python experiments/front_leg.py   (about 8 min on 2 CPU cores, mostly compilation)
Writes experiments/results/front_leg.json.
"""

import json
import sys
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import btslip_jax as bj
from btslip_jax.mechanics.controllers.nmf import FRONT_READINGS

RESULTS = Path(__file__).resolve().parent / "results"
TOL = 1e-7


def gait_row(model, S0, **kw):
    try:
        g = bj.find_gait(model, 1.0, S0=S0, tol=TOL, max_iter=60, **kw)
    except RuntimeError as e:
        return {"found": False, "error": str(e)}, None
    mult = np.abs(g.multipliers)
    return {"found": True, "S": g.S.tolist(), "speed": g.speed, "U": g.U.tolist(),
            "multiplier_moduli": mult.tolist(), "leading": float(mult[0]),
            "residual": g.residual, "step_time": g.step_time,
            "duty_factor": g.duty_factor}, g


def confirm(model, g):
    """A strictly stable gait again at rtol 1e-10, and a push walked from it."""
    walker = eqx.tree_at(lambda m: m.controller, model, model.controller.with_gains(
        jnp.asarray(g.U)))
    fine = bj.find_gait(bj.replace(walker, rtol=1e-10, atol=1e-11), 1.0, S0=g.S, U=g.U,
                        free_gain=0, tol=1e-8, max_iter=60)
    S0 = bj.rotate_trunk(walker, g.S, g.S[3] - 5 * bj.DEG, g.S[4] - 20 * bj.DEG)
    w = bj.walk(walker, S0, 50, rule="settled")
    return {"rtol_1e-10": {"residual": fine.residual, "U": fine.U.tolist(),
                           "multiplier_moduli": np.abs(fine.multipliers).tolist()},
            "push_walk": {"stable": bool(w.stable), "steps": int(w.n_steps),
                          "cause": bj.CAUSES[int(w.cause)],
                          "last_speeds": np.asarray(w.S[-4:, 0]).tolist()}}


def main():
    base = bj.find_gait(bj.nmf())
    rows = {}
    for front in FRONT_READINGS:
        model = bj.nmf(front=front)
        w = bj.walk(model, base.S, 50, rule="settled")
        (free, _), (pinned_row, pinned) = gait_row(model, base.S), gait_row(model, base.S,
                                                                             free_gain=0)
        row = {"walk_from_default": {"stable": bool(w.stable), "steps": int(w.n_steps),
                                     "cause": bj.CAUSES[int(w.cause)],
                                     "final_speed": float(w.final_speed)},
               "free_speed": free, "at_1_m_s": pinned_row}
        if pinned is not None and pinned_row["leading"] < 1:
            row["confirmed"] = confirm(model, pinned)
        rows[front] = row
        print(f"{front:9s} walk {row['walk_from_default']['steps']:2d} steps "
              f"({row['walk_from_default']['cause']}); free speed: "
              + (f"{free['speed']:.4f} m/s, |lambda| {np.round(free['multiplier_moduli'], 4)}"
                 if free["found"] else f"no gait ({free['error'][:60]})")
              + "; at 1 m/s: "
              + (f"g_HAM {pinned_row['U'][0]:.4f}, leading {pinned_row['leading']:.4f}"
                 if pinned_row["found"] else f"no gait ({pinned_row['error'][:60]})"),
              flush=True)
        if "confirmed" in row:
            c = row["confirmed"]
            print(f"          rtol 1e-10: residual {c['rtol_1e-10']['residual']:.2g}, |lambda| "
                  f"{np.round(c['rtol_1e-10']['multiplier_moduli'], 4)}; pushed walk "
                  f"{c['push_walk']['steps']} steps, speeds "
                  f"{np.round(c['push_walk']['last_speeds'], 5)}",
                  flush=True)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "front_leg.json"
    out.write_text(json.dumps(rows, indent=2))
    print(f"saved {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
