"""Every core: one JAX CPU device per core, so that sweeps run on all of them.

JAX runs a computation on one CPU device, and one device keeps about one core busy. The batched
engine splits its walks over all devices (`engine.batch_fn`), so on a CPU machine it uses every
core once JAX exposes one device per core. `use_all_cores` does that; it must run before JAX's
first computation (the device count is fixed when the backend starts). The command line and the
benchmarks call it; in a script, call it right after ``import btslip_jax``, or set
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` yourself. On an accelerator machine JAX's
default devices are the accelerators and this changes nothing.
"""

import os
import warnings

import jax


def use_all_cores(n=None, *, warn=True):
    """Expose n (default: the cores this process may use) CPU devices to JAX.

    An explicit ``--xla_force_host_platform_device_count`` in XLA_FLAGS wins. Returns the number
    of devices JAX will use; once the backend has started it changes nothing, warns (unless
    warn is false) and returns the current count.
    """
    if n is None:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        try:
            jax.config.update("jax_num_cpu_devices", int(n))
        except RuntimeError:  # the backend is already running
            if warn and jax.default_backend() == "cpu" and jax.device_count() < n:
                warnings.warn(f"use_all_cores: JAX already runs with {jax.device_count()} CPU "
                              f"device(s); call it before the first computation", stacklevel=2)
    return jax.device_count()
