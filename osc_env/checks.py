"""Input checks for every option that takes a number, in one family (numpy only).

Each check returns the value in its canonical type or raises a one-line
`ValueError` that names the option, the constraint and the value given, in the
style of MuJoCo's `rollout.py`: ``"timestep must be a finite number > 0 s,
got -0.01"``. Bools are never numbers here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["as_finite_array", "check_int", "check_real", "is_integer", "is_real"]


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
        v = float(value)  # type: ignore[arg-type]
        ok = math.isfinite(v)
        ok = ok and (low is None or (v > low if low_open else v >= low))
        ok = ok and (high is None or (v < high if high_open else v <= high))
    if not ok:
        if constraint is None:
            bounds = _bounds_text(low, high, low_open, high_open)
            constraint = f"a finite number {bounds}{unit}".rstrip()
        raise ValueError(f"{name} must be {constraint}, got {value!r}")
    return float(value)  # type: ignore[arg-type]


def check_int(name: str, value: object, *, low: int = 0, unit: str = "", optional: bool = False) -> int:
    """An integer (not a bool) >= `low`, as an int, or a ValueError.

    Args:
        name: the option's name.
        value: what was given.
        low: the smallest value allowed.
        unit: appended to the bound in the message, e.g. " steps".
        optional: None is allowed too (the caller handles it; the check
            returns it unchanged, typed as int for the caller's branch).
    """
    if optional and value is None:
        return value  # type: ignore[return-value]
    if not is_integer(value, low):
        kind = "a non-negative integer" if low == 0 and not unit else f"an integer >= {low}{unit}"
        raise ValueError(f"{name} must be {kind}{' or None' if optional else ''}, got {value!r}")
    return int(value)  # type: ignore[call-overload]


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
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be {what or f'an array of shape {shape}'}, got {value!r}") from exc
    if broadcast and arr.ndim == 0:
        arr = np.full(shape, float(arr))
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def check_choice(name: str, value: object, choices: Sequence[str]) -> str:
    """One of `choices`, or a ValueError listing them."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)}, got {value!r}")
    return value
