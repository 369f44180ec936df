"""Gradient-based tuning of the nmF reflex parameters with optax (docs/tuning.md).

`tune(model, objective, params, optimizer, steps)` minimizes (or, for "robustness",
maximizes) an objective of the walker's parameters with forward-mode gradients and returns
the tuned Model and a history; `make_objective` exposes each objective as a pure function of
an unconstrained parameter vector theta, differentiable with `jax.jacfwd`.
"""

from btslip_jax.analysis.tuning.loop import NMF_SEED, check_aux, tune, value, value_and_grad
from btslip_jax.analysis.tuning.objectives import (
    OBJECTIVES,
    ROBUST_SCALE,
    Objective,
    make_objective,
    push_sample,
    spectral_radius,
)
from btslip_jax.analysis.tuning.params import (
    PARAMS,
    apply_params,
    from_theta,
    natural_values,
    to_theta,
)

__all__ = ["NMF_SEED", "OBJECTIVES", "PARAMS", "ROBUST_SCALE", "Objective", "apply_params",
           "check_aux", "from_theta", "make_objective", "natural_values", "push_sample",
           "spectral_radius", "to_theta", "tune", "value", "value_and_grad"]
