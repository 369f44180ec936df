"""Bad input gives a clear ValueError (or TypeError for unknown names) naming the argument.

No test here simulates: a rejected input must be rejected before the first solve, and the
walk/step_map tests patch the simulation entry points so that reaching them fails at once
instead of compiling a walk.
"""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.analysis.gait import find_gait
from btslip_jax.mechanics.model import MODELS
from btslip_jax.simulation.walk import is_stable, walk

NAN, INF = float("nan"), float("inf")


# ----------------------------------------------------------------------------- fmch()
@pytest.mark.parametrize(
    "kw, name",
    [
        ({"k_N": -1.0}, "k_N"),
        ({"k_N": 0.0}, "k_N"),
        ({"k_N": NAN}, "k_N"),
        ({"k_N": INF}, "k_N"),
        ({"m": 0.0}, "m"),
        ({"m": NAN}, "m"),
        ({"J": -4.6}, "J"),
        ({"L0": 0.0}, "L0"),
        ({"g": -9.81}, "g"),
        ({"r_h": -0.1}, "r_h"),
        ({"r_h": 0.5}, "r_h"),
        ({"r_h": NAN}, "r_h"),
        ({"mu": -0.1}, "mu"),
        ({"mu": 1.5}, "mu"),
        ({"mu": NAN}, "mu"),
        ({"G": -0.26}, "G"),
        ({"G": NAN}, "G"),
        ({"phi_h0": INF}, "phi_h0"),
        ({"rtol": 0.0}, "rtol"),
        ({"atol": -1e-9}, "atol"),
        ({"rtol": NAN}, "rtol"),
        ({"max_phase_time": 0.0}, "max_phase_time"),
        ({"max_steps": 0}, "max_steps"),
        ({"speed": -1.0}, "speed"),
        ({"adjoint": "backward"}, "adjoint"),
    ],
)
def test_fmch_rejects(kw, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        bj.fmch(**kw)


def test_fmch_unknown_parameter():
    with pytest.raises(TypeError, match="k_n"):
        bj.fmch(k_n=40.0)


def test_fmch_accepts_boundary_values():
    # the open/closed ends of the documented ranges: G = 0 (free trunk), r_h = 0, mu in [0, 1]
    bj.fmch(G=0.0, r_h=0.0, mu=0.0)
    bj.fmch(mu=1.0)


# ----------------------------------------------------------------------------- nmf()
@pytest.mark.parametrize(
    "kw, name",
    [
        ({"k_N": -1.0}, "k_N"),
        ({"k_N": NAN}, "k_N"),
        ({"mu": 2.0}, "mu"),
        ({"T": 0.0}, "T"),
        ({"dP": -0.001}, "dP"),
        ({"T": NAN}, "T"),
        ({"HAM_w": 0.0}, "HAM_w"),
        ({"RF_w": -0.2}, "RF_w"),
        ({"w": -0.2}, "(RF|HAM)_w"),
        ({"RF_G": -1e-4}, "RF_G"),
        ({"HAM_G": NAN}, "HAM_G"),
        ({"HAM_phi_ref": NAN}, "HAM_phi_ref"),
        ({"RF_F_max": 0.0}, "RF_F_max"),
        ({"HAM_l_opt": -0.111}, "HAM_l_opt"),
        ({"RF_r0": 0.0}, "RF_r0"),
        ({"kappa": 0.0}, "(RF|HAM)_kappa"),
        ({"HAM_rho": -0.5}, "HAM_rho"),
        ({"rtol": -1.0}, "rtol"),
    ],
)
def test_nmf_rejects(kw, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        bj.nmf(**kw)


@pytest.mark.parametrize("key", ["XYZ_w", "HAM_sign", "RF_bogus", "gain"])
def test_nmf_unknown_parameter(key):
    with pytest.raises(TypeError, match=key):
        bj.nmf(**{key: 1.0})


# ----------------------------------------------------------------------------- find_gait, rules
@pytest.mark.parametrize("speed", [0.0, -1.0, NAN, INF])
def test_find_gait_rejects_speed(speed):
    with pytest.raises(ValueError, match=r"\bspeed\b"):
        find_gait(bj.fmch(), speed=speed)


def test_walk_rejects_rule():
    with pytest.raises(ValueError, match=r"\brule\b"):
        walk(bj.fmch(), (1.0, 1.0905, 0.0, math.pi / 2, 0.015), 5, rule="bogus")


def test_is_stable_rejects_rule():
    with pytest.raises(ValueError, match=r"\brule\b"):
        is_stable(np.ones(6), 5, 5, rule="always")


# ----------------------------------------------------------------------------- section states
class SimulationStarted(Exception):
    """Raised by the patched solver entry points: the input got past validation."""


@pytest.fixture
def no_simulation(monkeypatch):
    def boom(*args, **kwargs):
        raise SimulationStarted

    monkeypatch.setattr(jax.lax, "scan", boom)
    monkeypatch.setattr(diffrax, "diffeqsolve", boom)


def _S0(**changes):
    S = {"xd": 1.0, "y": 1.0905, "yd": 0.0, "phi": math.pi / 2, "phid": 0.015}
    S.update(changes)
    return np.array(list(S.values()))


def test_valid_start_reaches_simulation(no_simulation):
    # control for the tests below: a good S0 passes validation and reaches the solver
    with pytest.raises(SimulationStarted):
        walk(bj.fmch(), _S0(), 5)
    with pytest.raises(SimulationStarted):
        bj.step_map(bj.fmch(), _S0())


BAD_PHI = [-0.1, 0.0, math.pi, math.pi + 0.1, 3 * math.pi / 2]


@pytest.mark.parametrize("phi", BAD_PHI)
def test_walk_rejects_trunk_angle(phi, no_simulation):
    with pytest.raises(ValueError, match="phi"):
        walk(bj.fmch(), _S0(phi=phi))


@pytest.mark.parametrize("phi", BAD_PHI)
def test_step_map_rejects_trunk_angle(phi, no_simulation):
    with pytest.raises(ValueError, match="phi"):
        bj.step_map(bj.fmch(), _S0(phi=phi))


def test_walk_rejects_nan_phi(no_simulation):
    with pytest.raises(ValueError, match="phi"):
        walk(bj.fmch(), _S0(phi=NAN))


@pytest.mark.parametrize("field", ["xd", "y", "yd", "phid"])
def test_walk_rejects_nan_state(field, no_simulation):
    with pytest.raises(ValueError, match=rf"S0|\b{field}\b"):
        walk(bj.fmch(), _S0(**{field: NAN}))


# ----------------------------------------------------------------------------- the modules
# Each module checks its own fields in __check_init__ (btslip_jax.mechanics.checks): direct
# constructions, the factories and `replace` all go through it. No simulation here.
def _msg(name):
    return rf"\b{name}\b"


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"m": -1.0}, "m"),
        ({"m": NAN}, "m"),
        ({"J": INF}, "J"),
        ({"L0": -1.0}, "L0"),
        ({"g": 0.0}, "g"),
        ({"k_N": -3.0}, "k_N"),
        ({"r_h": 0.6}, "r_h"),
        ({"mu": -INF}, "mu"),
    ],
)
def test_body_rejects(kw, name):
    with pytest.raises(ValueError, match=rf"Body\.{name}\b"):
        bj.Body(**kw)


def test_body_message_states_the_range():
    with pytest.raises(ValueError, match=r"^Body\.m must be finite and > 0 kg, got -1\.0$"):
        bj.Body(m=-1.0)
    with pytest.raises(ValueError, match=r"Body\.r_h must be in \[0, 0\.5\) m"):
        bj.Body(r_h=0.5)


@pytest.mark.parametrize("value", [np.float64(-1.0), np.float32(NAN), jnp.asarray(-1.0),
                                   np.array([80.0, -1.0]), jnp.array([80.0, INF])])
def test_concrete_arrays_and_numpy_scalars_are_checked(value):
    with pytest.raises(ValueError, match=r"Body\.m\b"):
        bj.Body(m=value)


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"phi_ref": NAN}, "phi_ref"),
        ({"G": -1e-4}, "G"),
        ({"L_mtu0": 0.0}, "L_mtu0"),
        ({"r0": -0.1}, "r0"),
        ({"F_max": 0.0}, "F_max"),
        ({"l_opt": INF}, "l_opt"),
        ({"v_max_rel": 12.0}, "v_max_rel"),
        ({"v_max_rel": 0.0}, "v_max_rel"),
        ({"STIM0": -0.1}, "STIM0"),
        ({"w": 0.0}, "w"),
        ({"c": 0.5}, "c"),
        ({"N": 0.5}, "N"),
        ({"kappa": -5.0}, "kappa"),
        ({"rho": 1.5}, "rho"),
        ({"stim_smooth": -1e-3}, "stim_smooth"),
        ({"stim_min": 1.0}, "stim_min"),
        ({"sign": 0}, "sign"),
    ],
)
def test_muscle_rejects(kw, name):
    with pytest.raises(ValueError, match=rf"Muscle\.{name}\b"):
        bj.Muscle(**{"phi_ref": 3.291, "G": 0.624 / 2000.0, **kw})


def test_muscle_accepts_the_values_the_experiments_use():
    # experiments/nmf_readings.py: STIM0 = 0, Sat clipped at 0, v_max_rel down to -1e6; N = 1
    bj.Muscle(phi_ref=3.291, G=0.0, STIM0=0.0, stim_min=0.0, v_max_rel=-1e6, N=1.0, rho=1.0)


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: bj.FMCH(G=-0.26), r"FMCH\.G"),
        (lambda: bj.FMCH(phi_h0=NAN), r"FMCH\.phi_h0"),
        (lambda: bj.VirtualPivot(r=-0.1), r"VirtualPivot\.r"),
        (lambda: bj.VirtualPivot(r=INF), r"VirtualPivot\.r"),
        (lambda: bj.NMF(T=0.0), r"NMF\.T"),
        (lambda: bj.NMF(dP=NAN), r"NMF\.dP"),
        (lambda: bj.NMF(lags=0), r"NMF\.lags"),
        (lambda: bj.NMF(lags=2.0), r"NMF\.lags"),
        (lambda: bj.NMF(lags=True), r"NMF\.lags"),
        (lambda: bj.NMF(front="back"), r"NMF\.front"),
        (lambda: bj.NMF(dynamics="yes"), r"NMF\.dynamics"),
        (lambda: bj.NMF(HAM=bj.Muscle(phi_ref=3.0, G=0.0)), r"NMF\.HAM\.sign"),
    ],
)
def test_controllers_reject(make, name):
    with pytest.raises(ValueError, match=name):
        make()


def _preflex(**kw):
    t = np.linspace(0.0, 0.5, 5)
    args = {"nmf": bj.NMF(), "t_table": t, "A_table": np.full((5, 2), 0.1), "t_mid": 0.2,
            "step_time": 0.5, **kw}
    return bj.Preflex(**args)


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"t_table": np.array([0.0, 0.1, NAN, 0.3, 0.4])}, "t_table"),
        ({"t_table": np.array([0.0, 0.2, 0.1, 0.3, 0.4])}, "t_table"),
        ({"A_table": np.full((5, 2), INF)}, "A_table"),
        ({"A_table": np.full((4, 2), 0.1)}, "A_table"),
        ({"t_mid": -0.1}, "t_mid"),
        ({"step_time": 0.0}, "step_time"),
        ({"replay": "x"}, "replay"),
    ],
)
def test_preflex_rejects(kw, name):
    _preflex()  # control: the valid one builds
    with pytest.raises(ValueError, match=rf"Preflex\.{name}\b"):
        _preflex(**kw)


def test_lqr_policy_rejects_nan():
    ok = {k: jnp.zeros(2) for k in ("S_star", "U_star", "lo", "hi")}
    policy = bj.LQRPolicy(K=jnp.zeros((2, 5)), **ok)
    assert bj.replace(bj.nmf(), policy=policy, name="adaptive_nmf").policy is policy
    with pytest.raises(ValueError, match=r"LQRPolicy\.K\b"):
        bj.LQRPolicy(K=jnp.full((2, 5), NAN), **ok)


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"adjoint": "backward"}, "adjoint"),
        ({"rtol": 0.0}, "rtol"),
        ({"atol": NAN}, "atol"),
        ({"max_phase_time": -1.0}, "max_phase_time"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_steps": 100.0}, "max_steps"),
        ({"speed": INF}, "speed"),
        ({"policy": 3.0}, "policy"),
    ],
)
def test_model_rejects(kw, name):
    with pytest.raises(ValueError, match=rf"Model\.{name}\b"):
        bj.Model(body=bj.Body(), controller=bj.FMCH(), **kw)


# ----------------------------------------------------------------------------- replace
@pytest.mark.parametrize(
    "kw, name",
    [
        ({"k_N": -3.0}, "k_N"),
        ({"m": NAN}, "m"),
        ({"G": -1.0}, "G"),
        ({"adjoint": "backward"}, "adjoint"),
        ({"rtol": -1e-6}, "rtol"),
        ({"body": bj.Body(), "mu": 2.0}, "mu"),
    ],
)
def test_replace_rejects(kw, name):
    with pytest.raises(ValueError, match=_msg(name)):
        bj.replace(bj.fmch(), **kw)


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"HAM_G": NAN}, "HAM_G"),
        ({"RF_G": -1e-4}, "RF_G"),
        ({"w": 0.0}, "(RF|HAM)_w"),
        ({"T": 0.0}, "T"),
        ({"lags": 0}, "lags"),
        ({"front": "back"}, "front"),
    ],
)
def test_replace_rejects_nmf(kw, name, nmf_model):
    with pytest.raises(ValueError, match=_msg(name)):
        bj.replace(nmf_model, **kw)


def test_replace_routes_fields(nmf_model):
    m = bj.replace(nmf_model, k_N=30.0, HAM_G=1e-4, w=0.3, RF_w=0.25, T=0.002, rtol=1e-6)
    c = m.controller
    assert (m.body.k_N, c.HAM.G, c.HAM.w, c.RF.w, c.T, m.rtol) == (30.0, 1e-4, 0.3, 0.25,
                                                                   0.002, 1e-6)
    assert nmf_model.body.k_N == 40.0  # a copy
    assert bj.replace(bj.Body(), m=70.0).m == 70.0  # any module takes its own fields
    with pytest.raises(TypeError, match="HAM_G"):
        bj.replace(bj.fmch(), HAM_G=1e-4)


def test_vpp_walker_rejects_pivot():
    with pytest.raises(ValueError, match=r"\br_vpp\b"):
        bj.vpp_walker(r_vpp=NAN)
    with pytest.raises(ValueError, match=r"\br_vpp\b"):
        bj.vpp_walker(r_vpp=-0.5)
    with pytest.raises(TypeError, match=r"\br\b"):
        bj.vpp_walker(r=0.4)


@pytest.mark.parametrize("lags", [0, 1.5, True])
def test_nmf_rejects_lags(lags):
    with pytest.raises(ValueError, match=r"\blags\b"):
        bj.nmf(lags=lags)


# ----------------------------------------------------------------------------- traced values
def test_traced_values_are_not_checked():
    model = bj.fmch()
    k = jax.vmap(lambda k: bj.replace(model, k_N=k).body.k)(jnp.array([-1.0, 40.0]))
    assert float(k[0]) < 0  # built with k_N = -1 under vmap: not checked
    assert float(jax.jit(lambda g: bj.replace(model, G=g).controller.G)(-1.0)) == -1.0
    assert float(jax.grad(lambda m: bj.Body(m=m).k)(-80.0)) == pytest.approx(40 * 9.81)
    mu = jax.vmap(lambda x: bj.replace(bj.nmf(), HAM_G=x).controller.HAM.G)(jnp.array([NAN]))
    assert np.isnan(mu[0])
    jax.eval_shape(lambda m: bj.Body(m=m).k, jax.ShapeDtypeStruct((), float))
    bj.Body(m=jax.ShapeDtypeStruct((), float))  # abstract: not a concrete value


def test_tree_maps_do_not_construct(nmf_model):
    # unflattening (jax.tree.map, jit boundaries) skips __check_init__: arrays, tracers and
    # jax's object() sentinels all pass
    arrays = jax.tree.map(jnp.asarray, nmf_model)
    assert isinstance(arrays.controller.HAM.G, jax.Array)
    jax.tree.map(lambda _: object(), nmf_model)
    jax.tree.map(lambda _: None, bj.fmch())
    out = jax.jit(lambda m: jax.tree.map(lambda x: -x, m).body.k_N)(arrays)
    assert float(out) == -40.0


# ----------------------------------------------------------------------------- valid models
@pytest.mark.parametrize("name", sorted(MODELS))
def test_default_models_construct(name):
    assert isinstance(bj.build_model(name), bj.Model)


def test_factory_defaults_construct():
    for model in (bj.fmch(), bj.nmf(), bj.vpp_walker(), bj.nmf(dynamics=False, lags=4),
                  bj.nmf(front="mirrored", stim_min=0.0, STIM0=0.0, stim_smooth=1e-3),
                  bj.fmch(G=0.0, J=1e6, rtol=1e-11, atol=1e-12), bj.vpp_walker(r_vpp=-0.1)):
        assert isinstance(model, bj.Model)
