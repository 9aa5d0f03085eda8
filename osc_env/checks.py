"""Small input checks shared by every module that validates options."""

from __future__ import annotations

import numpy as np


def is_integer(value: object, minimum: int) -> bool:
    """Whether `value` is an integer (Python or numpy, not a bool) of at least `minimum`."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= minimum
