"""A/B in one process (tried, not kept; docs/engine.md, "Fast modes, tried"): the engine with
the lags' fast modes taken out of their forcing (`rk.fast_modes`, `Lane.modes`) and without
(`lane._field` given modes=None), 1024 random nmF starts about the gait, both compiled, then
3 warm runs each alternated on whatever cores the process has. Prints the median time, the
trial steps and the walking steps of each."""

import time

import jax
import numpy as np

import btslip_jax as bj
from btslip_jax.simulation import lane
from btslip_jax.simulation.engine import batch_fn, make_params

model = bj.nmf(rtol=1e-6, atol=1e-8)
gait = bj.find_gait(model)
rng = np.random.default_rng(0)
n = 1024
phi, phid = np.radians(rng.uniform(75, 105, n)), np.radians(rng.uniform(-100, 80, n))
S0 = np.array([np.asarray(bj.rotate_trunk(model, gait.S, a, b))
               for a, b in zip(phi, phid, strict=True)])
clock = np.zeros(n)
params = make_params(model, target_speed=float(gait.speed))
field = lane._field
exe = {}
for name in ("modes", "none"):
    lane._field = field if name == "modes" else (
        lambda model, method, ph, modes=None: field(model, method, ph, None))
    jax.clear_caches()
    t = time.perf_counter()
    exe[name] = jax.jit(lambda p, b: batch_fn(p, b)).lower(params, (S0, clock)).compile()
    print(name, "compile", round(time.perf_counter() - t, 1), flush=True)
lane._field = field
times, out = {k: [] for k in exe}, {}
for _ in range(3):
    for name, e in exe.items():
        t = time.perf_counter()
        out[name] = jax.block_until_ready(e(params, (S0, clock)))
        times[name].append(time.perf_counter() - t)
for name, c in out.items():
    print(name, "median", round(float(np.median(times[name])), 3), "s; trials",
          int(np.sum(c.trials)), "steps", int(np.sum(c.steps)), flush=True)
a, b = out["modes"], out["none"]
print("cells with other steps, cause or verdict:",
      int(np.sum((a.steps != b.steps) | (a.cause != b.cause) | (a.stable != b.stable))))
