"""Tests of the chunked, resumable, multi-device sweep engine."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btslip_jax import cache
from btslip_jax.simulation.memory import choose_chunk_size
from btslip_jax.simulation.sharding import pad_rows
from btslip_jax.simulation.sweep import chunk_bounds, sweep

REPO = Path(__file__).resolve().parents[1]
N_STEPS = 300


def logistic_cell(cell):
    """Final state, orbit mean and last two states of a logistic map (one cell)."""

    def step(carry, _):
        x, total = carry
        x = cell["r"] * x * (1.0 - x)
        return (x, total + x), x

    # elementwise only (the running sum lives in the carry): results are independent of the
    # batch shape, so chunked/sharded runs can be compared bitwise with a direct vmap
    (x, total), orbit = jax.lax.scan(step, (cell["x0"], 0.0 * cell["x0"]), None, length=N_STEPS)
    return {"x": x, "mean": total / N_STEPS, "tail": orbit[-2:]}


FN = jax.vmap(logistic_cell)


def make_inputs(n, seed=0):
    rng = np.random.default_rng(seed)
    dtype = jnp.zeros(()).dtype  # float64 when the package enables x64
    return {
        "x0": rng.uniform(0.05, 0.95, n).astype(dtype),
        "r": rng.uniform(2.5, 3.99, n).astype(dtype),
    }


def assert_tree_equal(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_helpers():
    assert chunk_bounds(10, 4) == [(0, 4), (4, 8), (8, 10)]
    x = np.arange(6).reshape(3, 2)
    np.testing.assert_array_equal(pad_rows(x, 5), [[0, 1], [2, 3], [4, 5], [0, 1], [0, 1]])
    # memory-limited, capped, and limited by N; always a multiple of the device count
    assert choose_chunk_size(10**6, 4, bytes_per_cell=1000, avail_per_device=10**6) == 4 * 500
    assert choose_chunk_size(10**9, 2, bytes_per_cell=1, avail_per_device=10**12) == 2 * 8192
    assert choose_chunk_size(5, 4, bytes_per_cell=1, avail_per_device=10**9) == 8
    assert choose_chunk_size(100, 3, bytes_per_cell=10**12, avail_per_device=10**9) == 3


def test_matches_direct_vmap_with_padding():
    inputs = make_inputs(1000)  # 1000 = 15 * 64 + 40: the last chunk is padded
    result, info = sweep(FN, inputs, chunk_size=64, progress=False)
    assert_tree_equal(result, jax.jit(FN)(inputs))
    assert all(isinstance(x, np.ndarray) for x in jax.tree_util.tree_leaves(result))
    assert result["tail"].shape == (1000, 2)
    assert info["chunks"] == 16 and info["resumed_chunks"] == 0 and info["chunk_size"] == 64
    assert info["devices"] == jax.device_count()
    assert info["compile_s"] > 0 and info["run_s"] > 0 and info["cells_per_s"] > 0


def test_single_trace_and_progress_lines(capsys):
    traces = []

    def counted(batch):
        traces.append(batch["x0"].shape)
        return FN(batch)

    inputs = make_inputs(20)
    result, info = sweep(counted, inputs, chunk_size=7, label="toy")
    assert len(traces) == 1  # one compilation for all 3 chunks (the last one padded 6 -> 7)
    assert_tree_equal(result, jax.jit(FN)(inputs))
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == info["chunks"] == 3
    assert lines[-1].startswith("[toy] chunk 3/3: 20/20 cells")
    assert all("cells/s" in s and "ETA" in s and "resumed 0 chunks" in s for s in lines)


def test_memory_released_after_a_compilation_not_after_a_cache_hit(monkeypatch):
    """The garbage collection and malloc_trim run after a compilation, not on a warm call
    (it took 0.4 s of a warm FMCH sweep of 0.64 s when it ran on every call)."""
    from btslip_jax.simulation import sharding

    released = []
    monkeypatch.setattr(sharding, "release_memory", lambda: released.append(1))

    def fresh(batch):  # a function of its own: its first sweep compiles
        return FN(batch)

    inputs = make_inputs(20)
    monkeypatch.setattr(sharding, "RELEASE_AFTER_S", 0.0)  # any compilation counts
    sweep(fresh, inputs, chunk_size=8, progress=False)
    assert released == [1]
    monkeypatch.setattr(sharding, "RELEASE_AFTER_S", 1.0)
    result, info = sweep(fresh, inputs, chunk_size=8, progress=False)  # JAX's cache: no work
    assert released == [1] and info["compile_s"] < 1.0
    assert_tree_equal(result, jax.jit(FN)(inputs))


def test_compiler_options_on_cpu(monkeypatch):
    """A sweep compiles with 512-bit vectors on CPU (`sharding.CPU_OPTIONS`), unless XLA_FLAGS
    sets the width itself; the options reach XLA (one that it does not know fails the
    sweep's compilation)."""
    from btslip_jax.simulation import sharding

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert sharding.compiler_options() == {"xla_cpu_prefer_vector_width": 512}
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX2 --xla_cpu_prefer_vector_width=256")
    assert sharding.compiler_options() == {}
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setattr(sharding, "CPU_OPTIONS", {"xla_no_such_option": 1})

    def fresh(batch):  # a function of its own: its sweep compiles
        return FN(batch)

    with pytest.raises(Exception, match="xla_no_such_option"):
        sweep(fresh, make_inputs(8), chunk_size=8, progress=False)


def test_auto_chunk_size():
    inputs = make_inputs(300)
    result, info = sweep(FN, inputs, progress=False)
    assert_tree_equal(result, jax.jit(FN)(inputs))
    assert info["chunk_size"] % jax.device_count() == 0
    assert 0 < info["chunk_size"] <= 300 + jax.device_count()
    assert info["bytes_per_cell"] > 0


def interrupt_after(n_chunks):
    def hook(ev):
        if ev["chunk"] + 1 >= n_chunks:
            raise KeyboardInterrupt

    return hook


def test_resume_after_interrupt(tmp_path):
    inputs, meta = make_inputs(230), {"model": "logistic", "steps": N_STEPS}
    ckpt = tmp_path / "ckpt"
    with pytest.raises(KeyboardInterrupt):
        sweep(FN, inputs, chunk_size=50, checkpoint=ckpt, meta=meta, progress=interrupt_after(2))
    done = sorted(p.name for p in ckpt.glob("chunk_*.npz"))
    assert done == ["chunk_000000.npz", "chunk_000001.npz"]
    assert not list(ckpt.glob(".*tmp*"))
    manifest = json.loads((ckpt / "manifest.json").read_text())
    package = manifest["meta"].pop("_package")
    assert manifest["chunk_size"] == 50 and manifest["meta"] == meta
    assert package == {"code": cache.code_hash(), "libraries": cache.libraries()}

    resumed, info = sweep(FN, inputs, chunk_size=50, checkpoint=ckpt, meta=meta, progress=False)
    assert info["resumed_chunks"] == 2 and info["chunks"] == 5
    uninterrupted, _ = sweep(FN, inputs, chunk_size=50, progress=False)
    assert_tree_equal(resumed, uninterrupted)

    # fully finished: nothing recomputed, nothing compiled; chunk size taken from the manifest
    again, info = sweep(FN, inputs, checkpoint=ckpt, meta=meta, progress=False)
    assert info["resumed_chunks"] == 5 and info["compile_s"] == 0.0 and info["chunk_size"] == 50
    assert_tree_equal(again, uninterrupted)


def test_other_code_refused(tmp_path):
    """A checkpoint written by other code of the package (or other libraries) is never
    resumed: its chunks would mix old and new results."""
    inputs, meta = make_inputs(40), {"model": "logistic", "steps": N_STEPS}
    sweep(FN, inputs, chunk_size=16, checkpoint=tmp_path, meta=meta, progress=False)
    path = tmp_path / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["meta"]["_package"]["code"] = "0" * 64  # as if written before an edit
    path.write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"meta keys differ: \['_package'\]"):
        sweep(FN, inputs, chunk_size=16, checkpoint=tmp_path, meta=meta, progress=False)


def test_mismatch_raises(tmp_path):
    inputs, meta = make_inputs(40), {"model": "logistic", "steps": N_STEPS}
    sweep(FN, inputs, chunk_size=16, checkpoint=tmp_path, meta=meta, progress=False)

    with pytest.raises(ValueError, match=r"meta keys differ: \['steps'\].*stored 300 vs now 301"):
        sweep(FN, inputs, chunk_size=16, checkpoint=tmp_path, meta={**meta, "steps": 301})
    with pytest.raises(ValueError, match=r"meta keys differ: \['extra'\]"):
        sweep(FN, inputs, chunk_size=16, checkpoint=tmp_path, meta={**meta, "extra": 1})
    other = {**inputs, "r": inputs["r"].copy()}
    other["r"][3] += 1e-3
    with pytest.raises(ValueError, match="grid/inputs differ"):
        sweep(FN, other, chunk_size=16, checkpoint=tmp_path, meta=meta)
    with pytest.raises(ValueError, match="chunk size differs: stored 16 vs now 8"):
        sweep(FN, inputs, chunk_size=8, checkpoint=tmp_path, meta=meta)
    with pytest.raises(ValueError, match="Refusing to mix"):
        sweep(FN, make_inputs(41), chunk_size=16, checkpoint=tmp_path, meta=meta)


MULTI_DEVICE_SCRIPT = textwrap.dedent(
    """
    import sys
    import jax
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    from tests.test_sweep import FN, make_inputs, N_STEPS
    from btslip_jax.simulation.sweep import sweep

    assert jax.device_count() == 2, jax.devices()
    inputs = make_inputs(230)
    fresh, info = sweep(FN, inputs, chunk_size=50, progress=False)
    assert info["devices"] == 2 and info["batch_size"] == 50, info
    odd, info = sweep(FN, inputs, chunk_size=7, progress=False)  # 7 cells -> batch of 8
    assert info["batch_size"] == 8, info
    meta = {"model": "logistic", "steps": N_STEPS}
    resumed, info = sweep(FN, inputs, chunk_size=50, checkpoint=sys.argv[2], meta=meta,
                          progress=False)
    assert info["resumed_chunks"] == 2, info
    np.savez(sys.argv[3], **{f"{k}_{name}": v for k, tree in
             [("fresh", fresh), ("odd", odd), ("resumed", resumed)] for name, v in tree.items()})
    """
)


def test_multi_device_bitwise_equal(tmp_path):
    inputs, meta = make_inputs(230), {"model": "logistic", "steps": N_STEPS}
    ref, info = sweep(FN, inputs, chunk_size=50, progress=False)
    # a 2-chunk checkpoint written here (one device) is resumed in the 2-device process
    ckpt = tmp_path / "ckpt"
    with pytest.raises(KeyboardInterrupt):
        sweep(FN, inputs, chunk_size=50, checkpoint=ckpt, meta=meta, progress=interrupt_after(2))

    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
        "JAX_PLATFORMS": "cpu",
        "JAX_ENABLE_X64": str(bool(jax.config.jax_enable_x64)),
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }
    out = tmp_path / "out.npz"
    proc = subprocess.run(
        [sys.executable, "-c", MULTI_DEVICE_SCRIPT, str(REPO), str(ckpt), str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(out) as z:
        for run in ("fresh", "odd", "resumed"):
            assert_tree_equal({k: z[f"{run}_{k}"] for k in ref}, ref)
