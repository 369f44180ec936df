"""`btslip stability`, `btslip shock` and `btslip basin --refine` (app/stability_commands.py):
bad input exits 2 with one line; one small real FMCH run each, in process, with the known
FMCH gait in place of the memoized gait search (the walks are the engine's)."""

import json

import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.analysis.directions import random_directions
from btslip_jax.app import cli, reproduce
from btslip_jax.constants import DEG

# the FMCH gait at 1 m/s (find_gait(bj.fmch()); checked in test_gait.py)
S_STAR = np.array([1.0, 1.0905786, 0.0, np.pi / 2, 0.0183976])


class _Gait:
    S, speed = S_STAR, 1.0


@pytest.fixture
def run(monkeypatch, capsys):
    """cli.main(argv) in this process: (exit code, stdout, stderr)."""
    monkeypatch.setattr(cli, "enable_compilation_cache", lambda: None)  # keep jax config here
    monkeypatch.setattr(reproduce, "gait_of", lambda model, speed=1.0: _Gait)

    def go(*argv):
        try:
            code = cli.main(list(argv))
        except SystemExit as e:
            code = e.code
        out, err = capsys.readouterr()
        return code, out, err

    return go


@pytest.mark.parametrize("argv, words", [
    (["stability", "--box", "phi=100:80"], "LO must be below HI"),
    (["stability", "--box", "phi=80:80"], "LO must be below HI"),
    (["stability", "--box", "phi=80"], "NAME=LO:HI"),
    (["stability", "--box", "knee=1:2"], "NAME=LO:HI"),
    (["stability", "--box", "phid=nan:5"], "finite"),
    (["stability", "--box", "phi=80:90", "--box", "phi=85:95"], "twice"),
    (["stability", "--n", "0"], ">= 1"),
    (["stability", "--width", "nan"], "> 0"),
    (["stability", "--width", "-0.1"], "> 0"),
    (["stability", "--width", "2"], "width"),
    (["stability", "--n", "10", "--width", "0.1"], "not both"),
    (["stability", "--rule", "often"], "settled"),
    (["stability", "--steps", "5"], ">= 11"),
    (["shock", "--direction", "1,0,0"], "5 comma-separated"),
    (["shock", "--direction", "1,0,0,0,x"], "number"),
    (["shock", "--direction", "0,0,0,0,0"], "nonzero"),
    (["shock", "--directions", "0"], ">= 1"),
    (["shock", "--tol", "nan"], "> 0"),
    (["shock", "--tol", "5", "--hi", "2"], "--hi"),
    (["shock", "--rule", "often"], "settled"),
    (["shock", "--sign", "2"], "both"),
    (["basin", "--refine", "--rule", "often"], "settled"),
    (["basin", "--refine", "--margin", "-1"], ">= 0"),
])
def test_bad_input_exits_2_one_line(run, argv, words):
    code, out, err = run(*argv, "--quiet")
    assert code == 2 and out == ""
    assert err.startswith("btslip: error:") and words in err, err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_stability_run(run, tmp_path):
    """50 starts, 10 steps: the command's fraction and interval are the library's with the
    same seed and box; --out saves the json (with the parameters), npz and png."""
    out = tmp_path / "st"
    code, text, _ = run("stability", "--n", "50", "--steps", "10", "--rule", "survive",
                        "--box", "phi=80:100", "--box", "phid=-60:60", "--seed", "3",
                        "--out", str(out), "--json", "--quiet")
    assert code == 0
    r = json.loads(text)
    lib = bj.basin_stability(bj.fmch(rtol=1e-6, atol=1e-8), _Gait,
                             {"phi": (80 * DEG, 100 * DEG), "phid": (-60 * DEG, 60 * DEG)}, 50,
                             seed=3, rule="survive", steps=10)
    assert r["n"] == 50 and r["stable"] == int(lib.stable.sum())
    assert r["fraction"] == lib.fraction and r["interval"] == list(lib.interval)
    assert r["interval"][0] <= r["fraction"] <= r["interval"][1]
    assert r["box"] == {"phi": [80.0, 100.0], "phid": [-60.0, 60.0]}
    saved = json.loads(out.with_suffix(".json").read_text())
    assert saved["parameters"]["seed"] == 3 and saved["fraction"] == r["fraction"]
    assert np.array_equal(np.load(out.with_suffix(".npz"))["stable"], lib.stable)
    assert out.with_suffix(".png").stat().st_size > 0


@pytest.mark.slow
def test_basin_refine_run(run, tmp_path):
    """The coarse grid (16 x 21 cells) by refinement from a lattice of every other cell: the
    area is the stable cells times the cell, the files are written."""
    out = tmp_path / "rb"
    code, text, _ = run("basin", "--refine", "--grid", "coarse", "--steps", "10", "--rule",
                        "survive", "--chunk", "256", "--out", str(out), "--json", "--quiet")
    assert code == 0
    r = json.loads(text)
    z = np.load(out.with_suffix(".npz"))
    assert r["refine"] and r["cells"] == 336 == z["stable"].size
    assert r["stable_cells"] == int(z["stable"].sum()) and 0 < r["walks"] <= 336
    assert r["area"] == pytest.approx(r["stable_cells"] * 4 * 0.3 / DEG)
    assert out.with_suffix(".png").stat().st_size > 0
    assert json.loads(out.with_suffix(".json").read_text())["parameters"]["refine"]


@pytest.mark.slow
def test_shock_run(run, tmp_path):
    """The critical push (sign -1) and shocks along 4 random directions: the json holds both,
    the minimum is the smallest of the per-direction values."""
    out = tmp_path / "sh"
    code, text, _ = run("shock", "--sign", "-1", "--steps-after", "12", "--push-tol", "2",
                        "--push-hi", "200", "--directions", "4", "--seed", "1", "--steps", "10",
                        "--tol", "0.05", "--out", str(out), "--json", "--quiet")
    assert code == 0
    r = json.loads(text)
    p = r["push_minus"]
    assert p["found"] and p["bracket"][1] - p["bracket"][0] <= 2 and p["value"] > 0
    assert "push_plus" not in r
    assert r["n_directions"] == 4 and r["minimum"] == min(r["values"])
    assert r["direction"] == pytest.approx(random_directions(4, 1)[r["argmin"]].tolist())
    z = np.load(out.with_suffix(".npz"))
    np.testing.assert_allclose(z["value"], r["values"])
    assert out.with_suffix(".png").stat().st_size > 0
