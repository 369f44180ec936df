"""`btslip_jax.cache`: the one key of the package's caches (code, libraries, parameters) and
`btslip reproduce` on top of it: reuse on an equal key, recompute (and say so) on a stale or
half-written one, resume after a kill. Cheap fake experiments: nothing is compiled."""

import ast
import io
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btslip_jax import cache
from btslip_jax.app import memo, reproduce, results
from btslip_jax.app.progress import Progress
from btslip_jax.simulation import exported

CFG = reproduce.PRESETS["quick"]


@pytest.fixture
def fresh_libraries():
    """libraries() is cached per process: clear it around a test that fakes a version."""
    cache.libraries.cache_clear()
    yield
    cache.libraries.cache_clear()


class Fakes:
    """Cheap experiments that count their calls; `fail` names one that raises (a kill)."""

    def __init__(self, names):
        self.calls = []
        self.fail = None
        self.experiments = {n: self._experiment(n) for n in names}

    def _experiment(self, name):
        def run(ctx, cfg):
            if name == self.fail:
                raise KeyboardInterrupt  # what a kill (Ctrl-C, SIGINT) raises mid-experiment
            self.calls.append(name)
            return {"x": np.arange(3.0) * cfg["strides"], "nested": {"y": np.ones(2)}}

        return run


@pytest.fixture
def fakes(monkeypatch):
    f = Fakes(["one", "two", "three"])
    monkeypatch.setattr(reproduce, "EXPERIMENTS", f.experiments)
    monkeypatch.setattr(reproduce, "report", lambda out: Path(out) / "report.md")
    return f


def run(out, **kw):
    """reproduce(out) with the log captured: returns the log's text."""
    log = io.StringIO()
    reproduce.reproduce(out, "quick", progress=Progress(stream=log, bar=False), **kw)
    return log.getvalue()


# ---- 1. no edit: a second run reuses ----------------------------------------------------


def test_second_run_reuses(tmp_path, fakes):
    first = run(tmp_path)
    assert fakes.calls == ["one", "two", "three"] and "reusing" not in first
    second = run(tmp_path)
    assert fakes.calls == ["one", "two", "three"]  # nothing computed again
    for name in ("one", "two", "three"):
        assert f"{name}: reusing cached results ({tmp_path / 'raw' / name}.json)" in second
    meta = json.loads((tmp_path / "raw" / "one.json").read_text())
    assert meta["key"] == reproduce.cache_key("one", CFG)
    assert meta["code"] == cache.code_hash() and meta["libraries"] == cache.libraries()
    np.testing.assert_array_equal(results.load_raw(tmp_path / "raw", "one")["x"],
                                  np.arange(3.0) * CFG["strides"])


def test_only_runs_the_named(tmp_path, fakes):
    run(tmp_path, only=["two"])
    assert fakes.calls == ["two"]
    run(tmp_path)
    assert fakes.calls == ["two", "one", "three"]


# ---- 2. a code edit makes results stale, a docstring or comment edit does not ------------

SCRIPT = textwrap.dedent('''
    import io, json, sys
    from pathlib import Path
    import numpy as np
    import btslip_jax
    from btslip_jax import cache
    from btslip_jax.app import reproduce as R
    from btslip_jax.app.progress import Progress

    calls = []

    def fake(ctx, cfg):
        calls.append(1)
        return {"x": np.arange(3.0)}

    R.EXPERIMENTS = {"fake": fake}
    R.report = lambda out: Path(out) / "report.md"
    log = io.StringIO()
    R.reproduce(sys.argv[1], "quick", progress=Progress(stream=log, bar=False))
    print(json.dumps({"file": btslip_jax.__file__, "code": cache.code_hash(),
                      "key": R.cache_key("fake", R.PRESETS["quick"]), "calls": len(calls),
                      "log": log.getvalue()}))
''')


def in_copy(root, out):
    """Run SCRIPT with the package copy under `root` imported (not the checkout's)."""
    env = {"PYTHONPATH": str(root), "JAX_PLATFORMS": "cpu", "PATH": os.environ["PATH"],
           "PYTHONDONTWRITEBYTECODE": "1"}
    p = subprocess.run([sys.executable, str(root / "run.py"), str(out)], env=env, cwd=root,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert Path(res["file"]).is_relative_to(root)
    return res


def edit_docs_and_comments(path):
    """Another module docstring, a comment, blank lines: the same code."""
    text = path.read_text()
    assert text.startswith('"""')
    path.write_text('"""Edited: ' + text[3:].replace("\n\n", "\n\n\n# an added comment\n", 1)
                    + "\n# a trailing comment\n")


def edit_a_number(path):
    """The first number in the module's code, plus one."""
    text = path.read_text()
    node = next(n for n in ast.walk(ast.parse(text)) if isinstance(n, ast.Constant)
                and type(n.value) in (int, float))
    lines = text.splitlines(keepends=True)
    line = lines[node.lineno - 1]
    lines[node.lineno - 1] = (line[:node.col_offset] + repr(node.value + 1)
                              + line[node.end_col_offset:])
    path.write_text("".join(lines))


def test_code_edit_is_stale_docstring_edit_is_not(tmp_path):
    root = tmp_path / "src"
    shutil.copytree(Path(cache.__file__).parent, root / "btslip_jax",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (root / "run.py").write_text(SCRIPT)
    out = tmp_path / "out"
    constants = root / "btslip_jax" / "constants.py"

    first = in_copy(root, out)
    assert first["calls"] == 1 and "fake: running" in first["log"]

    edit_docs_and_comments(constants)
    docs = in_copy(root, out)
    assert docs["code"] == first["code"] and docs["key"] == first["key"]
    assert docs["calls"] == 0 and "fake: reusing cached results" in docs["log"]

    edit_a_number(constants)
    edited = in_copy(root, out)
    assert edited["code"] != first["code"] and edited["key"] != first["key"]
    assert edited["calls"] == 1
    assert "fake: cached results are stale (code changed); recomputing" in edited["log"]


def test_code_of_ignores_docstrings_comments_and_layout():
    a = b'"""doc"""\nX = 1\n"""X\'s doc"""\ndef f(x):\n    """f doc"""\n    return x + 1\n'
    b = (b'"""another doc"""\n\n# a comment\nX = 1  # one\n"""X, documented"""\n\n\n'
         b'def f(x):\n    """f, documented at length"""\n    return x + 1\n')
    c = a.replace(b"x + 1", b"x + 2")
    assert cache.code_of(a) == cache.code_of(b) != cache.code_of(c)
    s1 = b'def f(x):\n    return x in {"a", "b", "c"}\n'
    s2 = b'def f(x):\n    return x in {"c", "b", "a"}\n'
    assert cache.code_of(s1) == cache.code_of(s2)  # a set constant: order-independent
    # asserts count as code (optimize=2 would drop them with the docstrings)
    d = b'def f(x):\n    assert x > 0\n    return x\n'
    assert cache.code_of(d) != cache.code_of(d.replace(b"x > 0", b"x > 1"))


def test_code_hash_covers_the_tree(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("A = 1\n")
    (tmp_path / "sub" / "b.py").write_text("B = 2\n")
    before = cache.code_hash(tmp_path)
    cache.code_hash.cache_clear()
    (tmp_path / "sub" / "b.py").write_text("B = 3\n")
    try:
        assert cache.code_hash(tmp_path) != before
    finally:
        cache.code_hash.cache_clear()


# ---- 3. parameters and libraries ----------------------------------------------------------


def test_key_depends_on_parameters(tmp_path, fakes, monkeypatch):
    key = reproduce.cache_key("one", CFG)
    assert key == reproduce.cache_key("one", dict(reversed(CFG.items())))  # canonical JSON
    assert key != reproduce.cache_key("two", CFG)
    assert key != reproduce.cache_key("one", {**CFG, "strides": 30})
    assert key != reproduce.cache_key("one", reproduce.PRESETS["paper"])
    assert cache.key("k", (1.0,)) != cache.key("k", (2.0,)) != cache.key("j", (2.0,))
    run(tmp_path, only=["one"])
    monkeypatch.setitem(reproduce.PRESETS, "quick", {**CFG, "strides": 30})
    log = run(tmp_path, only=["one"])
    assert fakes.calls == ["one", "one"]
    assert "one: cached results are stale (parameters changed); recomputing" in log


def test_key_depends_on_library_versions(tmp_path, fakes, monkeypatch, fresh_libraries):
    run(tmp_path, only=["one"])
    key = reproduce.cache_key("one", CFG)
    real = cache.version
    monkeypatch.setattr(cache, "version", lambda d: "99.0" if d == "diffrax" else real(d))
    cache.libraries.cache_clear()
    assert cache.libraries()["diffrax"] == "99.0"
    assert reproduce.cache_key("one", CFG) != key
    log = run(tmp_path, only=["one"])
    assert fakes.calls == ["one", "one"]
    assert "one: cached results are stale (libraries changed); recomputing" in log


def test_unkeyable_parameters():
    with pytest.raises(cache.Unkeyable):
        cache.key("k", lambda: 0)


# ---- 4. a killed run ------------------------------------------------------------------------


def test_interrupted_run_resumes(tmp_path, fakes):
    fakes.fail = "two"
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path)
    assert fakes.calls == ["one"]
    assert sorted(p.name for p in (tmp_path / "raw").iterdir()) == ["one.json", "one.npz"]
    fakes.fail = None
    log = run(tmp_path)
    assert fakes.calls == ["one", "two", "three"]  # one reused, the rest computed
    assert "one: reusing cached results" in log
    assert "two: running" in log and "three: running" in log


def test_half_written_experiment_is_recomputed(tmp_path, fakes):
    run(tmp_path)
    raw = tmp_path / "raw"
    (raw / "one.json").unlink()  # killed after the npz, before the json
    text = (raw / "two.json").read_text()
    (raw / "two.json").write_text(text[: len(text) // 2])  # a truncated json
    (raw / "three.npz").unlink()  # a json without its npz
    log = run(tmp_path)
    assert fakes.calls == ["one", "two", "three"] * 2
    assert "one: cached results are incomplete" in log
    assert "two: cached results are unreadable" in log
    assert "three: cached results are incomplete (three.npz is missing)" in log
    assert run(tmp_path).count("reusing cached results") == 3


def test_kill_while_writing_never_reuses_a_mismatched_pair(tmp_path, fakes, monkeypatch):
    """A recomputation killed between its npz and its json must not leave the old json (whose
    key may match again later) beside the new npz."""
    run(tmp_path, only=["one"])
    monkeypatch.setitem(reproduce.PRESETS, "quick", {**CFG, "strides": 30})
    write = results.atomic_write

    def killed_at_json(path, data):
        if path.suffix == ".json":
            raise KeyboardInterrupt
        write(path, data)

    monkeypatch.setattr(results, "atomic_write", killed_at_json)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path, only=["one"])
    assert not (tmp_path / "raw" / "one.json").exists()
    monkeypatch.setattr(results, "atomic_write", write)
    monkeypatch.setitem(reproduce.PRESETS, "quick", CFG)  # the first key again
    log = run(tmp_path, only=["one"])
    assert fakes.calls == ["one"] * 3 and "one: cached results are incomplete" in log
    np.testing.assert_array_equal(results.load_raw(tmp_path / "raw", "one")["x"],
                                  np.arange(3.0) * CFG["strides"])


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "f.bin"
    cache.atomic_write(path, b"old")

    def fail(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(cache.os, "replace", fail)
    with pytest.raises(KeyboardInterrupt):
        cache.atomic_write(path, b"new")
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["f.bin"]


# ---- 5. memo and exported go through the same key ----------------------------------------


def test_memo_and_export_keys_follow_code_and_libraries(tmp_path, monkeypatch, fresh_libraries):
    monkeypatch.setenv(memo.ENV, str(tmp_path))
    calls = []

    def compute():
        calls.append(1)
        return {"v": np.arange(3.0)}

    x = [jnp.zeros(3)]
    treedef = jax.tree.structure((([0],), {}))

    def export_key():
        return exported._key(test_memo_and_export_keys_follow_code_and_libraries, treedef, x,
                             ((None,), {}))

    memo.memo("t", (2.0,), compute)
    memo.memo("t", (2.0,), compute)
    first = export_key()
    assert calls == [1] and first == export_key()

    monkeypatch.setattr(cache, "code_hash", lambda: "edited")
    memo.memo("t", (2.0,), compute)
    assert calls == [1, 1] and export_key() != first
    monkeypatch.undo()

    monkeypatch.setenv(memo.ENV, str(tmp_path))
    monkeypatch.setattr(cache, "version", lambda d: "0.0")
    cache.libraries.cache_clear()
    memo.memo("t", (2.0,), compute)
    assert calls == [1, 1, 1] and export_key() != first
