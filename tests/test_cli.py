"""Tests of the `btslip` command line (gait, walk, continue, input validation) and of the
bifurcation-diagram figure."""

import json
import math
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from btslip_jax import fmch
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.app import cli
from btslip_jax.constants import CAUSES, DEG
from btslip_jax.mechanics.body import Body
from btslip_jax.simulation.dynamics import section_to_state

GAIT_KEYS = {"xd", "y", "yd", "phi", "phid", "multipliers", "multiplier_moduli", "step_time",
             "step_length", "duty_factor", "com_excursion", "speed", "residual"}
WALK_KEYS = {"stable", "steps", "cause", "final_speed"}
WALK_ARGS = ["--phi", "85", "--phid", "-20", "--steps", "10"]


# The library's own numbers, computed in a subprocess that shares the compilation cache with
# the CLI runs (radians; multipliers as [re, im] pairs).
REFERENCE = """
import json, math, sys
import numpy as np
from btslip_jax import fmch
from btslip_jax.app import cli
from btslip_jax.analysis.gait import find_gait
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.simulation.walk import walk_jit
cli.enable_compilation_cache()
model = fmch()
g = find_gait(model, 1.0)
w = walk_jit(model, rotate_trunk(model, g.S, 85 * math.pi / 180, -20 * math.pi / 180), 10)
gait = {k: getattr(g, k) for k in ("step_time", "step_length", "duty_factor", "com_excursion",
                                    "speed", "residual")}
gait["S"] = g.S.tolist()
gait["multipliers"] = [[m.real, m.imag] for m in np.asarray(g.multipliers).tolist()]
walk = {"stable": bool(w.stable), "n_steps": int(w.n_steps), "cause": int(w.cause),
        "final_speed": float(w.final_speed)}
json.dump({"gait": gait, "walk": walk}, sys.stdout)
"""


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """Subprocess environment with a persistent compilation cache shared across the module.

    EQX_ON_ERROR=nan: with equinox's default (raise), the implicit-function JVP of the event
    root finds carries a host callback (an error check), and JAX does not cache executables
    with host callbacks, so find_gait's Jacobian would be recompiled by every process. It
    changes nothing for runs without solver errors (none here), and makes the test ~2x cheaper.
    """
    return {**os.environ, "BTSLIP_CACHE": str(tmp_path_factory.mktemp("jax_cache")),
            "EQX_ON_ERROR": "nan"}


def start(env, *argv):
    return subprocess.Popen([sys.executable, "-m", "btslip_jax.app.cli", *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc, timeout=600):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


@pytest.fixture(scope="module")
def runs(env):
    """`btslip gait`, then `btslip walk`, which reuses the gait and the exported programs that
    `gait` stored in the cache, then the library reference, which reuses both (one after the
    other: run side by side, two processes compiled the same programs on the same cores)."""
    gait = finish(start(env, "gait", "--model", "fmch", "--json"))
    walk = finish(start(env, "walk", "--model", "fmch", *WALK_ARGS, "--json"))
    ref = subprocess.run([sys.executable, "-c", REFERENCE], env=env, capture_output=True,
                         text=True, timeout=600)
    code, out, err = ref.returncode, ref.stdout, ref.stderr
    assert code == 0, err
    return {"gait": gait, "walk": walk, "ref": json.loads(out)}


def parse(run):
    code, out, err = run
    assert code == 0, err
    assert "Traceback" not in err
    return json.loads(out)  # exactly one JSON object: json.loads rejects trailing text


def test_gait_json_matches_library(runs):
    g, ref = parse(runs["gait"]), runs["ref"]["gait"]
    assert GAIT_KEYS <= set(g)
    deg = np.array([1, 1, 1, 1 / DEG, 1 / DEG])
    want = np.asarray(ref["S"]) * deg  # phi, phid in deg and deg/s
    got = np.array([g[k] for k in ("xd", "y", "yd", "phi", "phid")])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    assert abs(g["phi"] - 90) < 1  # upright trunk, in degrees
    np.testing.assert_allclose(g["multipliers"], ref["multipliers"], atol=1e-9)
    moduli = np.hypot(*np.asarray(ref["multipliers"]).T)
    np.testing.assert_allclose(g["multiplier_moduli"], moduli, atol=1e-9)
    assert g["multiplier_moduli"] == sorted(g["multiplier_moduli"], reverse=True)
    for k in ("step_time", "step_length", "duty_factor", "com_excursion", "speed", "residual"):
        assert g[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-12), k


def test_walk_json_matches_library(runs):
    w, ref = parse(runs["walk"]), runs["ref"]["walk"]
    assert WALK_KEYS <= set(w)
    assert w["stable"] is ref["stable"]
    assert w["steps"] == ref["n_steps"]
    assert w["cause"] == CAUSES[ref["cause"]]
    assert w["final_speed"] == pytest.approx(ref["final_speed"], rel=1e-9)
    assert (w["phi"], w["phid"]) == (85.0, -20.0)


def test_progress_on_stderr(runs):
    assert "finding gait" in runs["walk"][2]


@pytest.mark.parametrize("argv, arg", [
    (["walk", "--phi", "190"], "--phi"),
    (["gait", "--speed", "0"], "--speed"),
    (["gait", "--speed", "nan"], "--speed"),
])
def test_bad_input_subprocess(env, argv, arg):
    code, out, err = finish(start(env, *argv), timeout=120)
    assert code == 2
    assert out == ""
    assert "Traceback" not in err
    assert err.startswith("btslip: error:") and arg in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, arg, allowed", [
    (["walk", "--phi", "190"], "--phi", "(0, 180)"),
    (["walk", "--phi", "0"], "--phi", "(0, 180)"),
    (["walk", "--phi", "abc"], "--phi", "number"),
    (["walk", "--phid", "inf"], "--phid", "finite"),
    (["walk", "--steps", "0"], "--steps", ">= 1"),
    (["walk", "--steps", "2.5"], "--steps", ">= 1"),
    (["walk", "--rule", "often"], "--rule", "settled"),
    (["gait", "--speed", "-1"], "--speed", "> 0"),
    (["gait", "--speed", "inf"], "--speed", "> 0"),
    (["gait", "--model", "slip"], "--model", "fmch"),
    (["dance"], "COMMAND", "gait"),
    (["continue", "--to", "1.5"], "--param", "required"),
    (["continue", "--param", "speed"], "--to", "required"),
    (["continue", "--param", "speed", "--to", "nan"], "--to", "finite"),
    (["continue", "--param", "speed", "--to", "1.5", "--max-points", "1"], "--max-points",
     ">= 2"),
    (["continue", "--param", "speed", "--to", "1.5", "--from-speed", "0"], "--from-speed",
     "> 0"),
    (["continue", "--param", "speed", "--to", "1.5", "--free-gain", "-1"], "--free-gain",
     ">= 0"),
])
def test_bad_input_messages(capsys, argv, arg, allowed):
    with pytest.raises(SystemExit) as e:
        cli.build_parser().parse_args(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("btslip: error:") and arg in err and allowed in err, err
    assert len(err.strip().splitlines()) == 1


def test_library_value_error_is_one_line(capsys, monkeypatch):
    def boom(args):
        raise ValueError("speed must be\na positive number")

    cmd = cli.Command("boom", "raises", lambda p: None, boom)
    monkeypatch.setattr(cli, "COMMANDS", [*cli.COMMANDS, cmd])
    monkeypatch.setattr(cli, "enable_compilation_cache", lambda: None)  # keep jax config here
    with pytest.raises(SystemExit) as e:
        cli.main(["boom"])
    assert e.value.code == 2
    assert capsys.readouterr().err == "btslip: error: speed must be a positive number\n"


def test_registry_lazy_command_and_printer(capsys, monkeypatch):
    cmd = cli.Command("echo", "echo", lambda p: p.add_argument("--x", type=float),
                      "json:loads")  # "module:function", resolved when run
    assert cli.resolve(cmd.run) is json.loads
    cli.emit({"a": np.float64(1.5), "b": [np.nan, 2], "ok": np.bool_(True)}, as_json=True)
    assert json.loads(capsys.readouterr().out) == {"a": 1.5, "b": [None, 2], "ok": True}
    cli.emit({"phi": 90.0, "stable": False}, units={"phi": "deg"})
    assert capsys.readouterr().out.splitlines() == ["phi     90 deg", "stable  false"]


def test_rotate_trunk_keeps_hip_and_velocity():
    model = fmch()
    S_star = np.array([1.0, 1.09, 0.01, math.pi / 2 + 0.02, 0.3])
    phis = np.linspace(1.0, 2.1, 7)
    S = jax.vmap(lambda p, w: rotate_trunk(model, S_star, p, w))(phis, -phis)
    assert S.shape == (7, 5)
    np.testing.assert_allclose(S[:, 3], phis)
    np.testing.assert_allclose(S[:, 4], -phis)
    np.testing.assert_allclose(S[:, [0, 2]], np.tile(S_star[[0, 2]], (7, 1)))
    body: Body = model.body
    hip = np.array([body.hip(section_to_state(body, s)) for s in S])
    hip0 = body.hip(section_to_state(body, S_star))
    np.testing.assert_allclose(hip, np.tile(np.array(hip0), (7, 1)), atol=1e-12)
    np.testing.assert_allclose(rotate_trunk(model, S_star, S_star[3], S_star[4]), S_star,
                               atol=1e-15)


# ---- continue ------------------------------------------------------------------------------


@pytest.mark.parametrize("argv, words", [
    (["--param", "foo", "--to", "1"], ["unknown parameter 'foo'", "valid: speed", "k_N"]),
    (["--param", "k_N", "--to", "-5"], ["outside the valid range of k_N"]),
    (["--param", "mu", "--to", "-1"], ["outside the valid range of mu"]),
    (["--param", "speed", "--to", "-0.5"], ["speed > 0"]),
    (["--param", "speed", "--to", "1.2", "--model", "nmf"], ["free a gain"]),
    (["--param", "speed", "--to", "1.2", "--free-gain", "0"], ["free_gain needs"]),
    (["--param", "HAM_G", "--to", "1.2", "--model", "nmf", "--free-gain", "7"],
     ["free_gain must index"]),
])
def test_continue_bad_input_fails_before_the_gait(capsys, monkeypatch, argv, words):
    """Bad arguments exit 2 with one line, before any gait is sought (nothing compiles)."""
    from btslip_jax.app import memo

    def no_gait(*a, **k):
        raise AssertionError("the gait was sought")

    monkeypatch.setattr(memo, "gait_of", no_gait)
    monkeypatch.setattr(cli, "enable_compilation_cache", lambda: None)
    with pytest.raises(SystemExit) as e:
        cli.main(["continue", "--quiet", *argv])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("btslip: error:") and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, err


def test_continue_no_gait_is_bad_input(capsys, monkeypatch):
    """find_gait's failure at --from-speed (a RuntimeError) is bad input: exit 2."""
    from btslip_jax.app import memo

    def fails(model, speed):
        raise RuntimeError("find_gait did not converge: residual 0.3")

    monkeypatch.setattr(memo, "gait_of", fails)
    monkeypatch.setattr(cli, "enable_compilation_cache", lambda: None)
    with pytest.raises(SystemExit) as e:
        cli.main(["continue", "--quiet", "--param", "speed", "--to", "1.5",
                  "--from-speed", "3"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err == "btslip: error: no gait of fmch at --from-speed 3.0: find_gait did not " \
                  "converge: residual 0.3\n"


@pytest.mark.slow  # 38 s after `runs` stored the gait, 50 s alone: the corrector compiles
def test_continue_json_fmch_speed(env, tmp_path):
    """A short FMCH speed branch: one JSON object, the file saved, the figure drawn."""
    from btslip_jax.analysis.branch import load_branch

    out = tmp_path / "branch"
    png = tmp_path / "branch.png"
    r = parse(finish(start(env, "continue", "--model", "fmch", "--param", "speed", "--to",
                           "1.05", "--max-points", "4", "--json", "--out", str(out),
                           "--plot", str(png))))
    assert {"model", "param", "from_speed", "to", "n_points", "p_range", "speed_range",
            "stable_ranges", "special", "stop", "points", "settings", "saved", "plot"} <= set(r)
    assert r["param"] == "speed" and r["stop"] in ("to", "max_points")
    assert 2 <= r["n_points"] == len(r["points"]) <= 4
    pts = r["points"]
    assert {"p", "speed", "S", "multiplier_moduli", "stable"} == set(pts[0])
    p = np.array([q["p"] for q in pts])
    assert p[0] == pytest.approx(1.0, abs=1e-9) and np.all(np.diff(p) > 0) and p[-1] <= 1.05
    assert all(q["stable"] for q in pts)  # the FMCH gaits near 1 m/s are stable
    assert r["stable_ranges"] == [[p[0], p[-1]]]
    assert abs(pts[0]["S"][3] - 90) < 1  # the trunk angle in degrees
    assert pts[0]["multiplier_moduli"][0] == pytest.approx(1.0, abs=1e-6)  # the neutral mode
    b = load_branch(out)
    np.testing.assert_allclose(b.p, p, rtol=1e-12)
    np.testing.assert_allclose(b.speed, [q["speed"] for q in pts], rtol=1e-12)
    np.testing.assert_allclose(b.S[:, 3] / DEG, [q["S"][3] for q in pts], rtol=1e-12)
    assert png.stat().st_size > 1000


def synthetic_branch(param="G", shift=0.0, neutral=True):
    """A Branch of 6 points built by hand (no simulation): stable, then unstable past a
    fold at the 4th point, a period doubling on the unstable part."""
    from btslip_jax.analysis.branch import Branch, SpecialPoint

    s = np.linspace(0, 1, 6)
    p = 0.2 + 0.1 * np.sin(2.5 * s) + shift  # turns back near s = 0.63
    S = np.tile([1.0, 1.09, 0.0, math.pi / 2, 0.1], (6, 1))
    S[:, 0] += 0.2 * s
    S[:, 3] += 0.05 * s
    mult = np.stack([[1.0, 0.5 + k, 0.3 * np.exp(1j * k), 0.3 * np.exp(-1j * k), -0.2 - k]
                     for k in np.linspace(0, 1, 6)]).astype(complex)
    stable = np.array([True, True, True, False, False, False])
    zeta = np.column_stack([S[:, 1:], np.zeros(6), p / 0.5])
    fold = SpecialPoint("fold", float(p.max()), S[3], np.array([0.26]), mult[3], 2, zeta[3],
                        0.0)
    pd = SpecialPoint("period_doubling", float(p[4]), S[4], np.array([0.26]), mult[4], 4,
                      zeta[4] * 0.5 + zeta[5] * 0.5, 0.0)
    return Branch(model=fmch(), param=param, p=p, S=S, U=np.full((6, 1), 0.26),
                  speed=S[:, 0] * 1.01, step_time=np.full(6, 0.5), multipliers=mult,
                  stable=stable, residual=np.full(6, 1e-12), tests=np.zeros((6, 4)),
                  zeta=zeta, special=(fold, pd), stop="flight",
                  settings={"neutral": neutral, "free_gain": None, "period": 1})


def test_branch_figure_writes_png(tmp_path):
    pytest.importorskip("matplotlib")
    from btslip_jax.app.figures import branch_figure

    b = synthetic_branch()
    path = branch_figure(b, tmp_path / "one.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    fan = [b, synthetic_branch(shift=0.05)]
    path = branch_figure(fan, tmp_path / "fan.png", y="phi", labels=["k_N = 1", "k_N = 2"],
                         title="a fan")
    assert path.stat().st_size > 5000
    for y in ("step_time", "xd", "phid"):
        assert branch_figure(b, tmp_path / f"{y}.png", y=y).stat().st_size > 5000
    with pytest.raises(ValueError, match="y must be one of"):
        branch_figure(b, tmp_path / "bad.png", y="energy")
    with pytest.raises(ValueError, match="labels"):
        branch_figure(fan, tmp_path / "bad.png", labels=["one"])


def test_continue_summary_of_a_branch():
    from btslip_jax.app.continue_command import _readable, branch_summary

    b = synthetic_branch()
    r = {"model": "fmch", "param": b.param, **branch_summary(b)}
    assert r["n_points"] == 6 and r["stop"] == "flight"
    assert r["stable_ranges"] == [[float(b.p[0]), float(b.p[2])]]
    assert [s["kind"] for s in r["special"]] == ["fold", "period_doubling"]
    np.testing.assert_allclose(r["special"][0]["multiplier_moduli"], np.abs(b.multipliers[3]))
    assert r["points"][5]["S"][3] == pytest.approx((math.pi / 2 + 0.05) / DEG)
    json.dumps(cli.jsonable(r), allow_nan=False)
    text = _readable(r)
    assert "points" not in text and "settings" not in text
    assert text["special_1"].startswith(f"fold at G = {b.p.max():.6g} (|multipliers| 1, ")
    assert text["special_2"].startswith("period_doubling at G = ")
    assert list(text)[-1] == "stop"
