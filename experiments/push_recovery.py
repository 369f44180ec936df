"""Figs. 5, 6, 7: push recovery of FMCH, nmF, adaptive nmF and preflex, and the Q/R study;
writes experiments/push_results.md (per-model figures next to the paper's claims)."""

from _common import HERE, run

from btslip_jax.app.claims import claims
from btslip_jax.app.report import load_results
from btslip_jax.app.results import load_raw


def table(out):
    p, q = load_raw(out / "raw", "push"), load_raw(out / "raw", "qr")
    lines = ["# Push recovery (phid := -50 deg/s at the touchdown of stride 4)", "",
             "| run | outcome | settle (s) | fall (s) | mean trunk range after push (deg) | "
             "mean hip energy/stride after push (J) | peak hip power after push (W) |",
             "|---|---|---|---|---|---|---|"]
    for name, r in [*p.items(), *q.items()]:
        k = int(r["push_stride"]) - 1
        outcome = "falls" if bool(r["fell"]) else ("recovers" if bool(r["recovered"])
                                                   else "walks, not settled")
        lines.append(f"| {name} | {outcome} | {float(r['settle_time']):.2f} | "
                     f"{float(r['fall_time']):.2f} | {r['phi_range'][k:].mean():.2f} | "
                     f"{r['energy'][k:].mean():.2f} | {r['peak_power'][k:].max():.0f} |")
    lines += ["", "## Claims (paper §3.2-3.3)", "",
              "| § | claim | paper | metric | ours | verdict |", "|---|---|---|---|---|---|"]
    lines += [f"| {' | '.join(r)} |" for r in claims(load_results(out / "raw"))
              if r.section in ("3.2", "3.3")]
    (HERE / "push_results.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    table(run(["push", "qr"], __doc__))
