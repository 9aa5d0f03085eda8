"""Input checks for every option that takes a number, in one family (numpy only).

Each check returns the value in its canonical type or raises a one-line
`ValueError` that names the option, the constraint and the value given, in the
style of MuJoCo's `rollout.py`: ``"timestep must be a finite number > 0 s,
got -0.01"``. Numbers of every kind behave alike: Python ints of any size,
floats and numpy scalars are numbers (a value too large for a float is "not
finite"); bools, strings, bytes, complex values and None never are, alone or
inside an array. Values are shown shortened (`show`), so a huge one still
makes a one-line message.
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Sequence

import numpy as np

__all__ = ["as_finite_array", "as_real_array", "check_int", "check_real", "is_integer", "is_real", "show"]

_REPR = reprlib.Repr()
_REPR.maxlong = 40
_REPR.maxstring = 60
_REPR.maxlist = _REPR.maxtuple = 12
_REPR.maxother = 80


def show(value: object) -> str:
    """`repr(value)`, shortened to one readable line (huge ints and long lists elided)."""
    if isinstance(value, np.ndarray):  # shown as the list it holds, like the sequence a user passes
        if value.size <= 12:
            return show(value.tolist())
        head = ", ".join(show(v) for v in value.ravel()[:6].tolist())
        return f"an array of shape {value.shape}: [{head}, ...]"
    return " ".join(_REPR.repr(value).split())


def is_integer(value: object, minimum: int) -> bool:
    """Whether `value` is an integer (Python or numpy, not a bool) of at least `minimum`."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and bool(value >= minimum)


def is_real(value: object) -> bool:
    """Whether `value` is a real number (int, float or numpy scalar, not a bool)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _bounds_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high:g}")
    return " and ".join(parts)


def check_real(
    name: str,
    value: object,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
    constraint: str | None = None,
) -> float:
    """A finite real number within the bounds, as a float, or a ValueError.

    Args:
        name: the option's name, as the user spells it.
        value: what was given.
        low: lower bound (None: none).
        high: upper bound (None: none).
        low_open: `low` itself is excluded.
        high_open: `high` itself is excluded.
        unit: appended to the bound in the message, e.g. " N m".
        constraint: the whole constraint text of the message instead of the
            generated "a finite number >= 0{unit}".

    Raises:
        ValueError: "`name` must be `constraint`, got `value!r`".
    """
    ok = is_real(value)
    if ok:
        try:
            v = float(value)  # type: ignore[arg-type]
        except OverflowError:  # an int too large for a float: not a finite number
            v = math.inf
        ok = math.isfinite(v)
        ok = ok and (low is None or (v > low if low_open else v >= low))
        ok = ok and (high is None or (v < high if high_open else v <= high))
    if not ok:
        if constraint is None:
            bounds = _bounds_text(low, high, low_open, high_open)
            constraint = f"a finite number {bounds}{unit}".rstrip()
        raise ValueError(f"{name} must be {constraint}, got {show(value)}")
    return float(value)  # type: ignore[arg-type]


def check_int(
    name: str, value: object, *, low: int = 0, high: int | None = None, unit: str = "", optional: bool = False
) -> int:
    """An integer (not a bool) in [`low`, `high`], as an int, or a ValueError.

    Args:
        name: the option's name.
        value: what was given.
        low: the smallest value allowed.
        high: the largest value allowed (None: no bound); options that size
            memory or time have one.
        unit: appended to the bound in the message, e.g. " steps".
        optional: None is allowed too (the caller handles it; the check
            returns it unchanged, typed as int for the caller's branch).
    """
    if optional and value is None:
        return value  # type: ignore[return-value]
    if not is_integer(value, low) or (high is not None and value > high):  # type: ignore[operator]
        if high is not None:
            kind = f"an integer in [{low}, {high}]{unit}"
        else:
            kind = "a non-negative integer" if low == 0 and not unit else f"an integer >= {low}{unit}"
        raise ValueError(f"{name} must be {kind}{' or None' if optional else ''}, got {show(value)}")
    return int(value)  # type: ignore[call-overload]


def as_real_array(name: str, value: object, *, what: str) -> np.ndarray:
    """`value` (a number, a sequence or an array of any shape) as a float64 array of real numbers.

    Python ints of any size, floats and numpy numbers convert as `float()`
    does; bools, strings, bytes, complex values and None, alone or inside,
    and ragged nestings raise. Not-finite results (NaN, inf, an int too large
    for a float) are left to the caller, which knows the option's wording.

    Raises:
        ValueError: "`name` must be `what`, got `value`".
    """
    bad = ValueError(f"{name} must be {what}, got {show(value)}")
    if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
        return value.astype(np.float64)
    if value is None or isinstance(value, (str, bytes, bool, np.bool_)):
        raise bad
    try:
        arr = np.asarray(value, dtype=object)
    except (ValueError, TypeError) as exc:  # ragged nestings numpy refuses
        raise bad from exc
    if arr.dtype.kind == "O":
        flat = arr.ravel()
        if not all(is_real(v) for v in flat):
            raise bad
        out = np.empty(arr.shape)
        for i, v in enumerate(flat):
            try:
                out.flat[i] = float(v)
            except OverflowError:
                out.flat[i] = math.inf
        return out
    raise bad


def as_finite_array(
    name: str,
    value: object,
    shape: tuple[int, ...],
    *,
    what: str | None = None,
    broadcast: bool = False,
) -> np.ndarray:
    """`value` as a finite float64 array of `shape`, or a ValueError.

    Args:
        name: the option's name.
        value: what was given.
        shape: the shape required.
        what: what the entries are, for the message, e.g. "3 joint velocities (rad/s)".
        broadcast: a scalar is broadcast to `shape`.
    """
    arr = as_real_array(name, value, what=what or f"an array of shape {shape}")
    if broadcast and arr.ndim == 0:
        arr = np.full(shape, float(arr))
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {show(arr.tolist())}")
    return arr


def check_choice(name: str, value: object, choices: Sequence[str]) -> str:
    """One of `choices`, or a ValueError listing them."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)}, got {value!r}")
    return value
