"""Results kept across runs, by the one key of the package's caches.

The command line needs the periodic gait of a model in almost every command (`gait`, `walk`,
`push`, `reproduce`), and finding one is a Newton solve through the step map. `memo(kind, args,
compute)` stores `compute()`'s result in ``$BTSLIP_RESULTS_DIR`` (the CLI sets it beside its
compilation cache) as ``KIND-KEY.pkl``, KEY being `btslip_jax.cache.key` of kind
``"memo/KIND"`` and the pickled arguments (a model with all its parameters, a speed): it
holds the package's code and the library versions too, so an edit of the code (other than a
comment or a docstring) or an upgrade computes again. Later runs return the stored result:
the same bytes, so the same output. Without the variable, or for arguments that cannot be
pickled, it is `compute()`. Files are written atomically; deleting the directory is always
safe.
"""

import os
import pickle
from pathlib import Path

from btslip_jax import cache

ENV = "BTSLIP_RESULTS_DIR"


def memo(kind, args, compute):
    """compute(), or its stored result for the same kind, args, code and libraries."""
    directory = os.environ.get(ENV)
    if not directory:
        return compute()
    try:
        key = cache.key(f"memo/{kind}", (kind, args))
    except cache.Unkeyable:
        return compute()
    path = Path(directory) / f"{kind}-{key}.pkl"
    try:
        return pickle.loads(path.read_bytes())
    except Exception:  # missing, truncated or foreign: compute again
        pass
    result = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    cache.atomic_write(path, pickle.dumps(result))
    return result


def gait_of(model, speed=1.0):
    """`find_gait(model, speed)`, memoized."""
    from btslip_jax.analysis.gait import find_gait

    return memo("gait", (model, float(speed)), lambda: find_gait(model, speed))
