"""Why does adaptive nmF with Q = 100 I fall after the push (paper Fig. 7 has it regulate fastest)?

For each LQR weighting (Q = 100 I, Q = R = I, R = 100 I) at the nmF gait: the gains K, the
closed-loop multipliers eig(A - B K), and the push of Fig. 5 (phid := -50 deg/s at the
touchdown of stride 4, 58 steps) under three gain clips: the package's [0.1, 3] U*, a wider
[0.01, 10] U*, and none. For each run: the outcome, the first gain changes after the push
(U_k - U*, in F_max units), how often a gain sits at a bound, and the linear prediction of the
first section after the push, S* + (A - B K)(S_k - S*), against the walk's. Prints a table and
writes experiments/results/qr_diagnosis.json.

Run: python experiments/qr_diagnosis.py   (about 4 min on 2 CPU cores)
"""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import btslip_jax as bj
from btslip_jax.analysis.tuning import NMF_SEED

RESULTS = Path(__file__).resolve().parent / "results"
CASES = {"Q100": (100.0, 1.0), "QR1": (1.0, 1.0), "R100": (1.0, 100.0)}
CLIPS = {"[0.1, 3] U* (package)": (0.1, 3.0), "[0.01, 10] U*": (0.01, 10.0),
         "none": (-np.inf, np.inf)}
STEPS, PUSH_STEP = 58, 6  # stride 4's touchdown is the touchdown of step 6


def run_case(model, gait, lin, q, r, clip):
    adaptive, _, _, K = bj.with_lqr(model, gait, q * np.eye(5), r * np.eye(2), gain_range=clip)
    pushes = np.full(STEPS, np.nan)
    pushes[PUSH_STEP] = -50 * bj.DEG
    w = bj.walk_jit(adaptive, jnp.asarray(gait.S), STEPS, pushes=jnp.asarray(pushes),
                    rule="survive")
    S, U, n = np.asarray(w.S), np.asarray(w.U), int(w.n_steps)
    U_star = np.asarray(gait.U)
    lo, hi = clip[0] * U_star, clip[1] * U_star
    k = PUSH_STEP + 1  # the first section after the push
    Acl = lin.A - lin.B @ K
    pred = np.asarray(gait.S) + Acl @ (S[k] - np.asarray(gait.S)) if n > k else None
    walked = U[PUSH_STEP + 1: n]
    return {
        "K": K.tolist(),
        "closed_loop_multipliers": np.sort(np.abs(np.linalg.eigvals(Acl)))[::-1].tolist(),
        "steps": n, "cause": bj.CAUSES[int(w.cause)],
        "first_gain_changes": (U[k: k + 4] - U_star).tolist(),
        "at_lower_bound": int(np.sum(np.isclose(walked, lo))),
        "at_upper_bound": int(np.sum(np.isclose(walked, hi))),
        "gain_steps": int(walked.size),
        "linear_prediction": None if pred is None else pred.tolist(),
        "walked_next": S[k + 1].tolist() if n > k + 1 else None,
        "prediction_error": None if pred is None or n <= k + 1
        else float(np.max(np.abs(pred - S[k + 1]))),
        "deviation_at_push": float(np.max(np.abs(S[k] - np.asarray(gait.S)))) if n > k else None,
    }


def main():
    model = bj.nmf()
    gait = bj.find_gait(model, S0=NMF_SEED)
    lin = bj.linearize(model, gait)
    out = {"gait_S": np.asarray(gait.S).tolist(), "U_star": np.asarray(gait.U).tolist(),
           "open_loop_multipliers": np.abs(lin.multipliers).tolist(), "runs": {}}
    print(f"{'case':6s} {'clip':22s} {'steps':>5s} {'cause':8s} {'|eig(A-BK)|':28s} "
          f"{'at lo/hi':>9s} {'pred err':>9s} first dU")
    for name, (q, r) in CASES.items():
        for clip_name, clip in CLIPS.items():
            res = run_case(model, gait, lin, q, r, clip)
            out["runs"][f"{name} {clip_name}"] = res
            err = res["prediction_error"]
            print(f"{name:6s} {clip_name:22s} {res['steps']:5d} {res['cause']:8s} "
                  f"{np.round(res['closed_loop_multipliers'], 3)!s:28s} "
                  f"{res['at_lower_bound']:4d}/{res['at_upper_bound']:<4d} "
                  f"{'n/a' if err is None else f'{err:.2e}':>9s} "
                  f"{np.round(res['first_gain_changes'][:2], 3).tolist()}", flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "qr_diagnosis.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
