"""Hip controllers. `base.AbstractController` is the interface the simulator asks of a
controller; FMCH (eq. 2.15), NMF (eqs. 2.7-2.13, 2.16), Preflex (§2.2.2) and VirtualPivot
(Maus et al. 2010, the template for a controller of your own) implement it."""

from btslip_jax.mechanics.controllers.base import (
    NO_STATE,
    AbstractController,
    AbstractReflexFree,
    AbstractUnclocked,
)
from btslip_jax.mechanics.controllers.fmch import FMCH
from btslip_jax.mechanics.controllers.nmf import HAM_PHI_REF, HAM_PHI_REF_TABLE3, NMF, NMFState
from btslip_jax.mechanics.controllers.preflex import Preflex
from btslip_jax.mechanics.controllers.virtual_pivot import VirtualPivot

__all__ = ["NO_STATE", "AbstractController", "AbstractReflexFree", "AbstractUnclocked", "FMCH",
           "HAM_PHI_REF", "HAM_PHI_REF_TABLE3", "NMF", "NMFState", "Preflex", "VirtualPivot"]
