"""The CoM excursion of the FMCH gait at 1 m/s against the VBLA weighting mu and the leg stiffness
k_N (paper: "about 5 cm"; the package's Table 2 reading: 2.2 cm).

For each (mu, k_N) on a small grid: the gait's CoM excursion (max - min CoM height over a
step), the VBLA angle of attack alpha at the mid-stance state (deg; the VBLA is followed
continuously in swing, so this is close to the touchdown angle) and 1 - sin(alpha) (the drop
of a leg of rest length landing at alpha, in L0). Prints the table and writes
experiments/results/com_excursion.json.

Run: python experiments/com_excursion.py   (about 3 min on 2 CPU cores)
"""

import json
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import btslip_jax as bj
from btslip_jax.simulation.dynamics import section_to_state

RESULTS = Path(__file__).resolve().parent / "results"
MUS = (0.20, 0.25, 0.30, 0.34, 0.40)
KS = (20.0, 30.0, 40.0)


def main():
    base = jax.tree.map(jnp.asarray, bj.fmch())  # parameters traced: one compilation
    rows = []
    S = None
    for k_N in KS:
        for mu in MUS:
            model = eqx.tree_at(lambda m: (m.body.mu, m.body.k_N), base,
                                (jnp.asarray(mu), jnp.asarray(k_N)))
            try:
                g = bj.find_gait(model, 1.0, S0=S)
            except RuntimeError as e:
                rows.append({"mu": mu, "k_N": k_N, "status": str(e)})
                print(f"mu {mu:.2f} k_N {k_N:4.0f}: {e}", flush=True)
                continue
            S = g.S  # continuation along mu
            q0 = section_to_state(model.body, jnp.asarray(g.S))
            alpha = float(model.body.attack_angle(q0))
            row = {"mu": mu, "k_N": k_N, "com_excursion_cm": 100 * g.com_excursion,
                   "alpha_deg": float(np.degrees(alpha)),
                   "one_minus_sin_alpha_cm": 100 * (1 - np.sin(alpha)),
                   "duty_factor": g.duty_factor, "step_length": g.step_length}
            rows.append(row)
            print(f"mu {mu:.2f} k_N {k_N:4.0f}: CoM excursion {row['com_excursion_cm']:.2f} cm,"
                  f" alpha at mid-stance {row['alpha_deg']:.1f} deg, 1 - sin(alpha) "
                  f"{row['one_minus_sin_alpha_cm']:.2f} cm, duty {g.duty_factor:.2f}",
                  flush=True)
        S = None
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "com_excursion.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
