"""Raw experiment results on disk: nested dicts of arrays as .npz, metadata as .json.

`save_raw` writes both atomically (`btslip_jax.cache.atomic_write`), the .json last and only
after removing the old one: a .json is there only for an experiment whose .npz was written
in full before it, so a run killed in the middle never leaves a half-written experiment that
looks finished (`btslip reproduce` takes the .json as the mark of a finished experiment).
"""

import io
import json

import numpy as np

from btslip_jax.cache import atomic_write


def _flatten(d, prefix=""):
    flat = {}
    for k, v in d.items():
        if isinstance(v, dict):
            flat.update(_flatten(v, f"{prefix}{k}/"))
        else:
            flat[f"{prefix}{k}"] = np.asarray(v)
    return flat


def _unflatten(flat):
    out = {}
    for key, v in flat.items():
        node = out
        *head, last = key.split("/")
        for h in head:
            node = node.setdefault(h, {})
        node[last] = v[()] if v.ndim == 0 else v
    return out


def save_raw(raw_dir, name, data, meta):
    """raw_dir/NAME.npz (data) and then raw_dir/NAME.json (meta), each written atomically."""
    raw_dir.mkdir(parents=True, exist_ok=True)
    (raw_dir / f"{name}.json").unlink(missing_ok=True)  # unfinished until the new one is there
    buf = io.BytesIO()
    np.savez(buf, **_flatten(data))
    atomic_write(raw_dir / f"{name}.npz", buf.getvalue())
    atomic_write(raw_dir / f"{name}.json", json.dumps(meta, indent=1, default=str).encode())


def load_raw(raw_dir, name):
    with np.load(raw_dir / f"{name}.npz", allow_pickle=False) as z:
        return _unflatten({k: z[k] for k in z.files})
