"""A continued branch of gaits, its special points, and its files (npz + json)."""

import dataclasses
import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

from btslip_jax.analysis.basin import versions
from btslip_jax.cache import atomic_write
from btslip_jax.mechanics.model import build_model, model_meta, parameters, replace

KINDS = ("fold", "unit_multiplier", "period_doubling", "neimark_sacker")
"""Special point kinds: fold (the branch turns back in p: a saddle-node, where a multiplier
passes +1, or, for a model whose gaits form a family by speed, also where that family turns
in speed, the slowest or fastest gait, with no multiplier at 1); unit_multiplier (a real
multiplier, other than a neutral one, through +1 where the branch does not turn: a gain
freed, or a neutral model's family meeting another); period_doubling (a real multiplier
through -1); neimark_sacker (a complex pair through modulus 1)."""


class SpecialPoint(NamedTuple):
    """kind (`KINDS`); p: the parameter there; S: Float[5] the section state; U: Float[m] the
    gains; multipliers: Complex[5] by modulus; index: it lies between points index and
    index + 1 of its branch; zeta: Float[6] the branch's scaled unknowns there; test: the
    test function's value there (its residual, ~0)."""

    kind: str
    p: float
    S: np.ndarray
    U: np.ndarray
    multipliers: np.ndarray
    index: int
    zeta: np.ndarray
    test: float

    def to_dict(self):
        return {"kind": self.kind, "p": self.p, "S": self.S.tolist(), "U": self.U.tolist(),
                "multipliers_abs": np.abs(self.multipliers).tolist(),
                "multipliers_re": self.multipliers.real.tolist(),
                "multipliers_im": self.multipliers.imag.tolist(), "index": self.index,
                "zeta": self.zeta.tolist(), "test": self.test}

    @classmethod
    def from_dict(cls, d):
        mult = np.asarray(d["multipliers_re"]) + 1j * np.asarray(d["multipliers_im"])
        return cls(d["kind"], float(d["p"]), np.asarray(d["S"]), np.asarray(d["U"]), mult,
                   int(d["index"]), np.asarray(d["zeta"]), float(d["test"]))


@dataclasses.dataclass(frozen=True)
class Branch:
    """A branch of period-k gaits of `model` in the parameter `param`, N points.

    p: Float[N] the parameter (its units: SI / rad, m/s for "speed"); S: Float[N 5] the
    section states; U: Float[N m] the gains (U[free_gain] solved for, where freed); speed:
    Float[N] mean walking speed (step length / step time, m/s); step_time: Float[N] s;
    multipliers: Complex[N 5] eigenvalues of dP^k/dS by modulus; stable: Bool[N] (every
    multiplier but a neutral one inside the unit circle by `margin`); residual: Float[N]
    max |F|; tests: Float[N 4] the test functions (`augmented.TESTS`); zeta: Float[N 6] the
    scaled unknowns; special: the special points; stop: why the branch ended ("to",
    "max_points", "range", a step failure cause, "corrector"); settings: the continuation's
    settings (free_gain, period, h, tol, pinned speed, ...).
    """

    model: object
    param: str
    p: np.ndarray
    S: np.ndarray
    U: np.ndarray
    speed: np.ndarray
    step_time: np.ndarray
    multipliers: np.ndarray
    stable: np.ndarray
    residual: np.ndarray
    tests: np.ndarray
    zeta: np.ndarray
    special: tuple
    stop: str
    settings: dict

    def __len__(self):
        return len(self.p)

    def ranges(self, stable=True):
        """The parameter intervals [(lo, hi), ...] spanned by runs of consecutive points that
        are (un)stable (a run that passes a fold spans its points' min and max)."""
        out, start = [], None
        for i, s in enumerate(self.stable):
            if s == stable and start is None:
                start = i
            if (s != stable or i == len(self) - 1) and start is not None:
                run = self.p[start:(i + 1 if s == stable else i)]
                out.append((float(run.min()), float(run.max())))
                start = None
        return out

    def to_dict(self):
        """JSON-able summary: points, multipliers' moduli, special points, settings."""
        return {"param": self.param, "stop": self.stop, "points": len(self),
                "p": self.p.tolist(), "speed": self.speed.tolist(), "S": self.S.tolist(),
                "U": self.U.tolist(), "step_time": self.step_time.tolist(),
                "multipliers_abs": np.abs(self.multipliers).tolist(),
                "stable": self.stable.tolist(), "residual": self.residual.tolist(),
                "stable_ranges": self.ranges(True),
                "special": [s.to_dict() for s in self.special], "settings": self.settings}


def model_spec(model):
    """What rebuilds `model` by `build_model` and `replace`: its factory's name, the solver
    settings, the body's and the controller's static readings (vbla; lags, front, ...) and
    every `parameters` value."""
    readings = {f.name: getattr(module, f.name) for module in (model.body, model.controller)
                for f in dataclasses.fields(module) if f.metadata.get("static", False)}
    return {"name": model.name, "rtol": model.rtol, "atol": model.atol,
            "max_phase_time": model.max_phase_time, "max_steps": model.max_steps,
            "readings": readings, "parameters": parameters(model)}


def model_from_spec(spec):
    """Inverse of `model_spec` (a model of the factories fmch, nmf, vpp)."""
    settings = {k: spec[k] for k in ("rtol", "atol", "max_phase_time", "max_steps")}
    model = build_model(spec["name"], **spec["readings"]) if spec["readings"] else \
        build_model(spec["name"])
    return replace(model, **settings, **spec["parameters"])


_ARRAYS = ("p", "S", "U", "speed", "step_time", "multipliers", "stable", "residual", "tests",
           "zeta")


def _stem(path):
    """PATH without a .npz / .json ending (a name such as mu_0.3 keeps its dot)."""
    path = Path(path)
    return path.with_suffix("") if path.suffix in (".npz", ".json") else path


def save_branch(branch: Branch, path):
    """Save as PATH.npz (the arrays) and PATH.json (param, stop, special points, settings,
    the model: `model_spec` and `model_meta`, versions); both written atomically."""
    import io

    path = _stem(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **{k: getattr(branch, k) for k in _ARRAYS})
    atomic_write(path.parent / f"{path.name}.npz", buf.getvalue())
    meta = {"param": branch.param, "stop": branch.stop, "settings": branch.settings,
            "special": [s.to_dict() for s in branch.special], "model": model_spec(branch.model),
            "model_leaves": model_meta(branch.model), "versions": versions()}
    atomic_write(path.parent / f"{path.name}.json",
                 json.dumps(meta, indent=1, default=str).encode())
    return path


def load_branch(path) -> Branch:
    """Inverse of `save_branch` (the model rebuilt from its spec)."""
    path = _stem(path)
    meta = json.loads((path.parent / f"{path.name}.json").read_text())
    with np.load(path.parent / f"{path.name}.npz") as a:
        arrays = {k: a[k] for k in _ARRAYS}
    return Branch(model=model_from_spec(meta["model"]), param=meta["param"],
                  special=tuple(SpecialPoint.from_dict(d) for d in meta["special"]),
                  stop=meta["stop"], settings=meta["settings"], **arrays)
