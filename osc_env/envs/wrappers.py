"""A route for learners with default settings: the factor action rescaled to a float32 [-1, 1] box.

`gym.make("OscId-1dof")` takes mass factors in a float64 `Box(0.5, 2.5)`: the
physical action, with a resolution far below 1e-7. A learner with default
settings (stable-baselines3's `PPO("MlpPolicy", env)`) samples a Gaussian of
mean 0 and standard deviation 1 and clips it to the box, so nearly all of its
first actions land on the box's low corner (0.5, a fall) and it learns
nothing. `UnitAction` presents the same env with a float32 `Box(-1, 1)`
action, mapped linearly onto the factor box: a = -1 is the low corner
(0.5), a = 0 its centre (1.5), a = +1 the high corner (2.5), so
f = 1.0 is a = -0.5. The ids `OscIdUnit-1dof`, `OscIdUnit-2dof` and
`OscIdUnit-3dof` are the OscId envs behind this wrapper; they take the same
options. `info["factors"]` holds the factors each action became.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from osc_env.core.checks import as_real_array, show


class UnitBox:
    """The linear map between unit actions in [-1, 1] and a factor box [low, high], per factor.

    a = -1 is the low corner, a = +1 the high corner; both directions are
    clipped to the box. `UnitAction` and the RL baselines (`baselines.rl`)
    use this one mapping.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)

    def to_factors(self, a: np.ndarray) -> np.ndarray:
        """The factors of unit actions a (any shape ending in the box's), float64, inside the box."""
        f = self.low + (np.asarray(a, dtype=np.float64) + 1.0) * (self.high - self.low) / 2
        return np.clip(f, self.low, self.high)

    def to_unit(self, factors: np.ndarray) -> np.ndarray:
        """The unit action of factors (the inverse of `to_factors`), float32."""
        f = np.asarray(factors, dtype=np.float64)
        return (2 * (f - self.low) / (self.high - self.low) - 1.0).astype(np.float32)


class UnitAction(gym.ActionWrapper):
    """The env's factor `Box(low, high)` as a float32 `Box(-1, 1)` of the same shape (`UnitBox`).

    Args:
        env: an env whose action space is a bounded `Box` (an OscId env).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        box = env.action_space
        if not isinstance(box, spaces.Box) or not (np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))):
            raise ValueError(f"UnitAction needs a bounded Box action space, got {box}")
        self.box = UnitBox(box.low, box.high)
        self.low, self.high = self.box.low, self.box.high
        self.shape: tuple[int, ...] = box.shape
        self.action_space = spaces.Box(-1.0, 1.0, shape=box.shape, dtype=np.float32)

    def action(self, action: Any) -> np.ndarray:
        """(dim,) unit action in [-1, 1] -> factors in [low, high] (float64); a ValueError outside."""
        shape = self.shape
        a = as_real_array("action", action, what=f"{shape[0]} numbers in [-1, 1]")
        if a.shape != shape:
            raise ValueError(f"action must have shape {shape}, got shape {a.shape}")
        if not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0):
            raise ValueError(f"action must be finite and in [-1, 1], got {show(action)}")
        return self.box.to_factors(a)

    def to_factors(self, a: np.ndarray) -> np.ndarray:
        """The factors of unit actions a (`UnitBox.to_factors`)."""
        return self.box.to_factors(a)

    def to_unit(self, factors: np.ndarray) -> np.ndarray:
        """The unit action of factors (`UnitBox.to_unit`)."""
        return self.box.to_unit(factors)


def make_unit_env(**kwargs: Any) -> UnitAction:
    """Entry point of the `OscIdUnit-*` ids: `UnitAction(OscIdEnv(**kwargs))`."""
    from osc_env.envs.chain import OscIdEnv

    return UnitAction(OscIdEnv(**kwargs))
