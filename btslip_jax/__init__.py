"""btslip-jax: differentiable, batched simulation of the neuromuscular BTSLIP walker."""

import os

# Equinox's runtime error checks (inside optimistix/lineax) are host callbacks, which keep
# compiled code out of JAX's persistent cache; with "nan" a failed inner solve returns NaN,
# which the step map reports as a solver failure. Override by setting EQX_ON_ERROR yourself.
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from btslip_jax.mechanics.body import Body  # noqa: E402
from btslip_jax.mechanics.controllers import FMCH, NMF, Preflex  # noqa: E402
from btslip_jax.mechanics.model import Model, fmch, nmf, replace  # noqa: E402
from btslip_jax.mechanics.muscle import Muscle  # noqa: E402
from btslip_jax.simulation.devices import use_all_cores  # noqa: E402
from btslip_jax.simulation.step import CAUSES, StepInfo, step_map  # noqa: E402

__all__ = ["Body", "FMCH", "NMF", "Preflex", "Model", "Muscle", "CAUSES", "StepInfo", "fmch",
           "nmf", "replace", "step_map", "use_all_cores"]
