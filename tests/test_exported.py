"""`simulation.exported` (jax.export artifacts across processes) and `app.memo` (results
across runs): same results as plain jit, no tracing in a later process, floats are inputs and
ints are baked in, transformations fall back to tracing."""

import json
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btslip_jax.app import memo
from btslip_jax.simulation import exported

MODULE = textwrap.dedent('''
    import jax.numpy as jnp
    from btslip_jax.simulation.exported import exported_jit

    TRACES = []

    @exported_jit
    def f(params, x, n, scale=1.0):
        TRACES.append(1)  # runs only while tracing
        y = x
        for _ in range(n):  # n is baked in (a Python int)
            y = jnp.sin(y) * params["a"] + scale
        return {"y": y, "lstsq": jnp.linalg.lstsq(params["A"], x)[0], "n": n}
''')

RUN = textwrap.dedent('''
    import json, sys
    import numpy as np
    import btslip_jax  # float64
    import mod
    a, n = float(sys.argv[1]), int(sys.argv[2])
    A = np.array([[2.0, 1.0], [1.0, 3.0], [0.5, 0.1]])
    out = mod.f({"a": a, "A": A}, np.array([0.1, 0.2, 0.3]), n, scale=0.5)
    print(json.dumps({"y": np.asarray(out["y"]).tolist(), "n": out["n"],
                      "lstsq": np.asarray(out["lstsq"]).tolist(), "traces": len(mod.TRACES)}))
''')


def reference(a, n):
    x = np.array([0.1, 0.2, 0.3])
    y = x
    for _ in range(n):
        y = np.sin(y) * a + 0.5
    A = np.array([[2.0, 1.0], [1.0, 3.0], [0.5, 0.1]])
    return y, np.linalg.lstsq(A, x, rcond=None)[0]


@pytest.fixture
def workdir(tmp_path):
    (tmp_path / "mod.py").write_text(MODULE)
    (tmp_path / "run.py").write_text(RUN)
    return tmp_path


def run(workdir, a, n, export=True):
    env = {"PYTHONPATH": str(workdir), "JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"}
    if export:
        env[exported.ENV] = str(workdir / "export")
    p = subprocess.run([sys.executable, str(workdir / "run.py"), str(a), str(n)], env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def artifacts(workdir):
    return sorted(p.name for p in (workdir / "export").glob("*.jaxexport"))


def test_later_process_loads_instead_of_tracing(workdir):
    first = run(workdir, 1.5, 3)
    assert first["traces"] == 1 and len(artifacts(workdir)) == 1
    second = run(workdir, 1.5, 3)
    assert second["traces"] == 0  # deserialized, not traced
    assert second == {**first, "traces": 0}  # the same bits
    y, lstsq = reference(1.5, 3)
    np.testing.assert_allclose(first["y"], y, rtol=1e-14)
    np.testing.assert_allclose(first["lstsq"], lstsq, rtol=1e-12)  # LAPACK's ormqr exported
    assert first["n"] == 3  # a non-array output comes back as it was
    plain = run(workdir, 1.5, 3, export=False)
    assert plain["traces"] == 1
    np.testing.assert_allclose(plain["y"], first["y"], rtol=1e-14)


def test_floats_are_inputs_ints_are_baked_in(workdir):
    run(workdir, 1.5, 3)
    other_a = run(workdir, 0.7, 3)  # another parameter value: the same artifact
    assert other_a["traces"] == 0 and len(artifacts(workdir)) == 1
    np.testing.assert_allclose(other_a["y"], reference(0.7, 3)[0], rtol=1e-14)
    other_n = run(workdir, 1.5, 4)  # another step count: another program
    assert other_n["traces"] == 1 and len(artifacts(workdir)) == 2
    np.testing.assert_allclose(other_n["y"], reference(1.5, 4)[0], rtol=1e-14)


def test_transformations_trace_as_usual(tmp_path, monkeypatch):
    monkeypatch.setenv(exported.ENV, str(tmp_path))
    f = exported.exported_jit(lambda x, c: jnp.sin(c * x))
    x = jnp.array([0.3, 0.4])
    np.testing.assert_allclose(f(x, 2.0), np.sin(2 * np.asarray(x)), rtol=1e-15)
    np.testing.assert_allclose(jax.jacfwd(f)(x, 2.0), np.diag(2 * np.cos(2 * np.asarray(x))),
                               rtol=1e-14)
    np.testing.assert_allclose(jax.vmap(f, (0, None))(x, 2.0), np.sin(2 * np.asarray(x)),
                               rtol=1e-15)
    assert len(list(tmp_path.glob("*.jaxexport"))) == 1  # only the direct call was exported


def test_memo_stores_by_arguments(tmp_path, monkeypatch):
    calls = []

    def compute(v):
        calls.append(v)
        return {"v": np.arange(3.0) * v}

    assert memo.memo("t", (2.0,), lambda: compute(2.0))["v"].tolist() == [0, 2, 4]  # no dir
    monkeypatch.setenv(memo.ENV, str(tmp_path))
    first = memo.memo("t", (2.0,), lambda: compute(2.0))
    again = memo.memo("t", (2.0,), lambda: compute(2.0))
    other = memo.memo("t", (3.0,), lambda: compute(3.0))
    assert calls == [2.0, 2.0, 3.0]  # the second call with 2.0 was read back
    np.testing.assert_array_equal(again["v"], first["v"])
    assert other["v"].tolist() == [0, 3, 6]
    assert len(list(tmp_path.glob("t-*.pkl"))) == 2


def test_a_damaged_artifact_is_exported_again(workdir):
    first = run(workdir, 1.5, 3)
    (name,) = artifacts(workdir)
    (workdir / "export" / name).write_bytes(b"not an export")
    again = run(workdir, 1.5, 3)
    assert again["traces"] == 1 and again["y"] == first["y"]
    assert run(workdir, 1.5, 3)["traces"] == 0  # the rewritten artifact loads
