"""Results kept across runs, by a hash of everything they depend on.

The command line needs the periodic gait of a model in almost every command (`gait`, `walk`,
`push`, `reproduce`), and finding one is a Newton solve through the step map. `memo(kind, args,
compute)` stores `compute()`'s result in ``$BTSLIP_RESULTS_DIR`` (the CLI sets it beside its
compilation cache) under a hash of `kind`, of the pickled arguments (a model with all its
parameters, a speed) and of the package source and library versions (`exported`'s key), and
returns the stored result in later runs: the same bytes, so the same output. Without the
variable, or for arguments that cannot be pickled, it is `compute()`. Deleting the directory
is always safe.
"""

import hashlib
import os
import pickle
from pathlib import Path

from btslip_jax.simulation.exported import atomic_write, environment

ENV = "BTSLIP_RESULTS_DIR"


def memo(kind, args, compute):
    """compute(), or its stored result for the same kind, args and package source."""
    directory = os.environ.get(ENV)
    try:
        blob = pickle.dumps((kind, args))
    except (pickle.PicklingError, TypeError, AttributeError):
        directory = None
    if not directory:
        return compute()
    key = hashlib.sha256(blob + environment().encode()).hexdigest()[:32]
    path = Path(directory) / f"{kind}-{key}.pkl"
    try:
        return pickle.loads(path.read_bytes())
    except Exception:  # missing, truncated or foreign: compute again
        pass
    result = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, pickle.dumps(result))
    return result


def gait_of(model, speed=1.0):
    """`find_gait(model, speed)`, memoized."""
    from btslip_jax.analysis.gait import find_gait

    return memo("gait", (model, float(speed)), lambda: find_gait(model, speed))
