"""Raw experiment results on disk: nested dicts of arrays as .npz, metadata as .json."""

import json

import numpy as np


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
    raw_dir.mkdir(parents=True, exist_ok=True)
    np.savez(raw_dir / f"{name}.npz", **_flatten(data))
    (raw_dir / f"{name}.json").write_text(json.dumps(meta, indent=1, default=str))


def load_raw(raw_dir, name):
    with np.load(raw_dir / f"{name}.npz", allow_pickle=False) as z:
        return _unflatten({k: z[k] for k in z.files})
