"""Fig. 8: basins of attraction of FMCH, nmF and adaptive nmF; writes
experiments/basin_results.md (areas and ratios next to the paper's)."""

from _common import HERE, run

from btslip_jax.app.results import load_raw


def table(out):
    b = load_raw(out / "raw", "basin")
    a_f = float(b["fmch"]["area"])
    lines = ["# Basins of attraction (rule `settled`, 50 steps)", "",
             "| model | cells | stable | area (deg^2/s) | ratio to FMCH | paper |",
             "|---|---|---|---|---|---|"]
    paper = {"fmch": "1", "nmf": "~2", "adaptive": "largest"}
    for name, r in b.items():
        s = r["stable"]
        lines.append(f"| {name} | {s.size} | {int(s.sum())} | {float(r['area']):.0f} | "
                     f"{float(r['area']) / a_f:.2f} | {paper[name]} |")
    (HERE / "basin_results.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    table(run(["basin"], __doc__))
