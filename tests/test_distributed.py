"""Sweeps across processes: `simulation.distributed` settings, and a basin walked by two
processes on localhost (jax.distributed, gloo) equal to a single-process run, killed and
resumed from its checkpoint. The processes are subprocesses (tests/distributed_worker.py);
every wait has a timeout, so a hung collective fails the test instead of hanging it."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from btslip_jax.app import cli
from btslip_jax.simulation import distributed

REPO = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).with_name("distributed_worker.py")
TIMEOUT = 300  # s for every group of processes (a cold run takes ~60 s on 2 busy cores)


# ---- settings --------------------------------------------------------------------------------


def test_settings_sources(monkeypatch):
    for k in (distributed.ENV_COORDINATOR, distributed.ENV_NUM_PROCESSES,
              distributed.ENV_PROCESS_ID):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv(distributed.ENV_DETECT, "0")  # a CI job under SLURM, say
    env = {distributed.ENV_COORDINATOR: "10.0.0.1:1234", distributed.ENV_NUM_PROCESSES: "4",
           distributed.ENV_PROCESS_ID: "3"}
    assert distributed.settings(environ={}) is None  # nothing asked: one process
    assert distributed.settings("h:1", 2, 1, environ=env) == ("h:1", 2, 1)  # arguments win
    assert distributed.settings(environ=env) == ("10.0.0.1:1234", 4, 3)
    assert distributed.settings("h:1", 1, 0, environ={}) is None  # a run of one process
    assert distributed.initialize() is False  # nothing asked in this environment


@pytest.mark.parametrize("args, match", [
    (("h:1", None, None), "missing num_processes, process_id"),
    ((None, 2, 0), "missing coordinator"),
    (("h:1", 2, 2), r"process_id must be in \[0, num_processes\)"),
    (("h:1", 2, -1), "process_id must be in"),
    (("h:1", 0, 0), "num_processes must be >= 1"),
    (("h", 2, 0), "HOST:PORT"),
    (("h:0", 2, 0), "HOST:PORT"),
    (("h:1", "two", 0), "num_processes must be an integer"),
])
def test_settings_inconsistent(args, match):
    with pytest.raises(ValueError, match=match):
        distributed.settings(*args, environ={})


def test_settings_environment_incomplete():
    with pytest.raises(ValueError, match="environment.*missing BTSLIP_PROCESS_ID"):
        distributed.settings(environ={distributed.ENV_COORDINATOR: "h:1",
                                      distributed.ENV_NUM_PROCESSES: "2"})


def test_cluster_detection():
    slurm = {"SLURM_JOB_ID": "7", "SLURM_STEP_NODELIST": "n[1-2]", "SLURM_NTASKS": "2",
             "SLURM_PROCID": "1", "SLURM_LOCALID": "0"}
    assert distributed.settings(environ=slurm) == "slurm"
    assert distributed.settings(environ={**slurm, "SLURM_STEP_NUM_TASKS": "1"}) is None
    assert distributed.settings(environ={**slurm, "SLURM_NTASKS": "1"}) is None
    assert distributed.settings(environ={**slurm, distributed.ENV_DETECT: "0"}) is None
    assert distributed.settings(environ={k: v for k, v in slurm.items()
                                         if k != "SLURM_STEP_NODELIST"}) is None  # sbatch
    ompi = {"OMPI_MCA_orte_hnp_uri": "1.0;tcp://10.0.0.1:3", "OMPI_COMM_WORLD_SIZE": "2"}
    assert distributed.settings(environ=ompi) == "ompi"
    assert distributed.settings(environ={**ompi, "OMPI_COMM_WORLD_SIZE": "1"}) is None


def test_cli_cluster_arguments(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["basin", "--num-processes", "2", "--process-id", "0"])
    assert e.value.code == 2 and "missing coordinator" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["basin", "--coordinator", "localhost:1", "--num-processes", "2",
                  "--process-id", "2"])
    assert e.value.code == 2 and "process_id must be in" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["basin", "--coordinator", "localhost"])
    assert e.value.code == 2 and "HOST:PORT" in capsys.readouterr().err


# ---- two processes -----------------------------------------------------------------------


def free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.fixture
def env():
    """No cluster or multi-process settings inherited (a CI job under SLURM, say)."""
    drop = ("SLURM_", "OMPI_", "PMI_", "PMIX_", "BTSLIP_", "JAX_COORDINATOR", "XLA_FLAGS")
    env = {k: v for k, v in os.environ.items() if not k.startswith(drop)}
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return {**env, "JAX_PLATFORMS": "cpu", "PYTHONPATH": path, "BTSLIP_DISTRIBUTED": "0"}


def start(env, out, cache, *args):
    return subprocess.Popen([sys.executable, str(WORKER), "--out", str(out), "--cache",
                             str(cache), *map(str, args)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def start_group(env, out, cache, n, *args):
    """n processes of one run on localhost."""
    coordinator = f"localhost:{free_port()}"
    return [start(env, out, cache, "--coordinator", coordinator, "--num-processes", n,
                  "--process-id", i, *args) for i in range(n)]


def wait_all(procs, timeout=TIMEOUT):
    """[(returncode, stderr)]; kills every process and fails if they are not done in time."""
    deadline = time.monotonic() + timeout
    done = []
    try:
        for p in procs:
            _, err = p.communicate(timeout=max(deadline - time.monotonic(), 1))
            done.append((p.returncode, err))
    except subprocess.TimeoutExpired:
        for p in procs:
            p.kill()
        logs = [p.communicate()[1][-2000:] for p in procs]
        pytest.fail(f"processes still running after {timeout} s (a hung collective?): {logs}")
    return done


def load(out, i):
    with np.load(f"{out}.{i}.npz") as z:
        basin = {k: z[k] for k in z.files}
    return basin, json.loads(Path(f"{out}.{i}.json").read_text())


def test_basin_on_two_processes_equals_one(env, tmp_path):
    """A 4 x 4 FMCH basin (4 chunks of 4 cells) on 2 processes x 2 CPU devices: every process
    returns the single-process basin; process 0 alone writes the checkpoint."""
    cache, ckpt = tmp_path / "jax_cache", tmp_path / "ckpt"
    ref = start(env, tmp_path / "ref", cache, "--job", "basin")  # alone, meanwhile
    group = start_group(env, tmp_path / "two", cache, 2, "--job", "basin", "--devices", 2,
                        "--checkpoint", ckpt)
    for rc, err in wait_all([ref, *group]):
        assert rc == 0, err[-3000:]
    want, ref_info = load(tmp_path / "ref", 0)
    assert ref_info["processes"] == 1 and ref_info["chunks"] == 4, ref_info
    assert 0 < want["stable"].sum() < want["stable"].size  # both outcomes
    assert sorted(p.name for p in ckpt.iterdir()) == \
        [f"chunk_{i:06d}.npz" for i in range(4)] + ["manifest.json"]
    for i in range(2):  # every process returns the whole basin
        got, info = load(tmp_path / "two", i)
        assert info["processes"] == 2 and info["devices"] == 4, info
        for k in ("stable", "steps", "cause"):
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)
        # the same walks; XLA's arithmetic may differ by ulps between batch widths
        np.testing.assert_allclose(got["final_speed"], want["final_speed"], rtol=1e-6)


def test_stopped_run_resumes_on_other_devices(env, tmp_path):
    """A sweep of 230 cells in chunks of 50 on 2 processes x 1 device, stopped after 2 chunks,
    resumed by 2 processes x 2 devices: the same bits as one process without a checkpoint."""
    cache, ckpt = tmp_path / "jax_cache", tmp_path / "ckpt"
    job = ("--job", "logistic", "--chunk", 50, "--checkpoint", ckpt)
    ref = start(env, tmp_path / "ref", cache, "--job", "logistic", "--chunk", 64)
    first = start_group(env, tmp_path / "first", cache, 2, *job, "--stop-after", 2)
    (rc, err), *stopped = wait_all([ref, *first])
    assert rc == 0, err[-3000:]
    assert [r for r, _ in stopped] == [3, 3], [e[-3000:] for _, e in stopped]
    assert sorted(p.name for p in ckpt.iterdir()) == ["chunk_000000.npz", "chunk_000001.npz",
                                                       "manifest.json"]
    again = start_group(env, tmp_path / "again", cache, 2, *job, "--devices", 2)
    for rc, err in wait_all(again):
        assert rc == 0, err[-3000:]
    want, _ = load(tmp_path / "ref", 0)
    for i in range(2):
        got, info = load(tmp_path / "again", i)
        assert info["devices"] == 4 and info["batch_size"] == 52, info
        assert info["resumed_chunks"] == 2 and info["computed"] == [2, 3, 4], info
        for k in want:
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)


def test_different_sweeps_refused(env, tmp_path):
    """Processes given different inputs stop with a ValueError instead of mixing them."""
    procs = [start(env, tmp_path / "x", tmp_path / "jax_cache", "--job", "logistic",
                   "--coordinator", coordinator, "--num-processes", 2, "--process-id", i,
                   "--seed", i)
             for coordinator in [f"localhost:{free_port()}"] for i in range(2)]
    for rc, err in wait_all(procs):
        assert rc == 1 and "were given different sweeps" in err, err[-3000:]


def test_slurm_launch_detected(env, tmp_path):
    """Two tasks of a (simulated) SLURM step join without any setting: JAX reads the step."""
    port = free_port()
    procs = []
    for i in range(2):
        slurm = {"SLURM_JOB_ID": "4242", "SLURM_STEP_NODELIST": "localhost",
                 "SLURM_NTASKS": "2", "SLURM_PROCID": str(i), "SLURM_LOCALID": str(i),
                 "JAX_COORDINATOR_PORT": str(port), "BTSLIP_DISTRIBUTED": "1"}
        procs.append(start({**env, **slurm}, tmp_path / "slurm", tmp_path / "jax_cache",
                           "--job", "logistic", "--chunk", 64))
    for rc, err in wait_all(procs):
        assert rc == 0, err[-3000:]
    for i in range(2):
        _, info = load(tmp_path / "slurm", i)
        assert info["processes"] == 2 and info["devices"] == 2, info
