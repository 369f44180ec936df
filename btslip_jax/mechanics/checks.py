"""Field checks of the model's modules: one helper, one message format.

Every `equinox.Module` of a model (`Body`, `Muscle`, the controllers, `Model`, `LQRPolicy`)
checks its fields in `__check_init__`, which equinox runs at the end of every construction
(the constructor, `dataclasses.replace`, `btslip_jax.replace`, the factories), so an invalid
model is refused where it is built. A bad field raises `FieldError` (a `ValueError`) whose
message names the class, the field, the allowed values and the value given, e.g.

    Body.m must be finite and > 0 kg, got -1.0

Only concrete values are checked: Python and numpy numbers, numpy arrays and concrete jax
arrays. A jax Tracer (a model built inside jit, vmap, grad), an abstract array
(`jax.ShapeDtypeStruct`) or anything else that is not a number or a numeric array (e.g. the
`object()` sentinels of a pytree manipulation) passes silently. Note that pytree unflattening
(`jax.tree.map`, `eqx.tree_at`, jit's boundaries) does not construct: it runs no check.
"""

import numbers

import jax
import numpy as np


class FieldError(ValueError):
    """An invalid field value: `owner` (class name), `field`, `rule` (the allowed values, in
    words) and `value`. `alias` is the name the caller used for it, where that differs (a
    factory keyword such as HAM_w for Muscle.w)."""

    def __init__(self, owner, field, rule, value, alias=None):
        self.owner, self.field, self.rule, self.value, self.alias = owner, field, rule, value, alias
        where = f"{owner}.{field}" if alias is None else f"{alias} ({owner}.{field})"
        super().__init__(f"{where} must be {rule}, got {_show(value)}")

    def renamed(self, alias):
        """The same error, reported under the caller's name `alias`."""
        return FieldError(self.owner, self.field, self.rule, self.value, alias)


def _show(value):
    if isinstance(value, (str, tuple)) or value is None:
        return repr(value)
    try:
        a = np.asarray(value)
    except Exception:  # anything that does not convert is shown as it is
        return repr(value)
    if a.ndim == 0 and np.issubdtype(a.dtype, np.floating):
        return repr(float(a))
    if a.ndim == 0 and np.issubdtype(a.dtype, np.integer) and not isinstance(value, bool):
        return repr(int(a))
    if a.ndim > 0 and np.issubdtype(a.dtype, np.number):
        return np.array2string(a, threshold=8)
    return repr(value)


def concrete(value):
    """`value` as a numpy array if it is a concrete number or numeric array, else None (a
    Tracer, an abstract or non-addressable array, anything else: not checked)."""
    if isinstance(value, jax.core.Tracer):
        return None
    if isinstance(value, jax.Array):
        if not value.is_fully_addressable or value.is_deleted():
            return None
    elif not isinstance(value, (numbers.Number, np.ndarray, np.generic)):
        return None
    a = np.asarray(value)
    if not (np.issubdtype(a.dtype, np.number) or a.dtype == np.bool_):
        return None
    return a


def _rule(lo, hi, lo_open, hi_open, unit, integer):
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        rule = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}{u}"
        return ("an integer " if integer else "") + rule
    if lo is not None:
        rule = f"{'>' if lo_open else '>='} {lo:g}{u}"
    elif hi is not None:
        rule = f"{'<' if hi_open else '<='} {hi:g}{u}"
    else:
        return "an integer" if integer else "finite" + (f" ({unit})" if unit else "")
    return ("an integer " if integer else "finite and ") + rule


def check_field(owner, field, value, lo=None, hi=None, *, lo_open=False, hi_open=False,
                unit="", integer=False):
    """Raise `FieldError` unless the concrete `value` (every element of an array) is finite
    and in the range given by lo, hi (None: unbounded; lo_open / hi_open: that end excluded)
    and, with integer=True, an integer (a Python or numpy int, not a bool). unit names the
    unit in the message. Tracers and non-numeric values pass (`concrete`)."""
    rule = _rule(lo, hi, lo_open, hi_open, unit, integer)
    if integer and (not isinstance(value, (numbers.Integral, np.integer))
                    or isinstance(value, (bool, np.bool_))):
        raise FieldError(owner, field, rule, value)
    a = concrete(value)
    if a is None:
        return
    with np.errstate(invalid="ignore"):
        a = a.astype(float)
        ok = np.isfinite(a)
        if lo is not None:
            ok &= (a > lo) if lo_open else (a >= lo)
        if hi is not None:
            ok &= (a < hi) if hi_open else (a <= hi)
    if not np.all(ok):
        raise FieldError(owner, field, rule, value)


def _same_kind(value, choice):
    if isinstance(choice, bool):
        return isinstance(value, (bool, np.bool_))
    if isinstance(choice, numbers.Integral):
        return (isinstance(value, (numbers.Integral, np.integer))
                and not isinstance(value, (bool, np.bool_)))
    return isinstance(value, type(choice))


def check_choice(owner, field, value, choices):
    """Raise `FieldError` unless `value` is one of `choices` and of the same kind (a str, a
    bool, an int; numpy scalars count as their kind): "1" is not 1, 1 is not True."""
    if not any(_same_kind(value, c) and value == c for c in choices):
        raise FieldError(owner, field, f"one of {tuple(choices)!r}", value)
