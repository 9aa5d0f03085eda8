"""Every integer option is kept as a Python int after its check, every real one as a Python float.

A numpy scalar kept as given overflows later: `steps=np.uint8(255)` made
`steps + 1` wrap to 0 (an IndexError deep in the measurement). Each case
builds the env with the option in one numpy dtype, checks the stored type and
runs one short experiment.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import osc_env  # noqa: F401  (registers the envs)

INT_DTYPES = [np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64]
FLOAT_DTYPES = [np.float16, np.float32, np.float64, np.longdouble]

#: Integer options of the single env and a value each (capped to what the dtype holds).
INT_OPTIONS = {"steps": 300, "delay": 2, "n_links": 1, "width": 64, "height": 64}
#: Real options and a value each (exact enough in float16).
REAL_OPTIONS = {
    "timestep": 1 / 60,
    "fall_window": 1.5,
    "damping": 0.01,
    "frictionloss": 1e-3,
    "torque_limit": 50.0,
    "angle_noise": 1e-4,
    "rate_noise": 1e-3,
    "torque_noise": 1e-2,
    "hysteresis": 3.0,
    "fall_penalty": 100.0,
    "randomize": 0.1,
}
#: The vector env's own integer options.
VECTOR_INT_OPTIONS = {"num_envs": 2, "nthread": 1}


def _value(dtype: type, value: float) -> Any:
    if np.issubdtype(dtype, np.integer):
        return dtype(min(int(value), int(np.iinfo(dtype).max)))
    return dtype(value)


def _stored(env: Any, name: str) -> Any:
    """The value the env kept for option `name`: its experiment config's field, else its own attribute."""
    config = getattr(env, "config", None)
    if config is not None and hasattr(config, name):
        return getattr(config, name)
    return getattr(env, name)


def _cases(options: dict[str, float], dtypes: list[type]) -> list[Any]:
    return [pytest.param(name, dtype, id=f"{name}-{dtype.__name__}") for name in options for dtype in dtypes]


ALL_CASES = _cases(INT_OPTIONS, INT_DTYPES) + _cases(REAL_OPTIONS, FLOAT_DTYPES)


@pytest.mark.parametrize(("name", "dtype"), ALL_CASES)
def test_single_env_keeps_python_numbers(name: str, dtype: type) -> None:
    value = _value(dtype, {**INT_OPTIONS, **REAL_OPTIONS}[name])
    options = {"steps": 300, name: value}
    env = gym.make("OscId-1dof", **options)
    kept = _stored(env.unwrapped, name)
    assert type(kept) is (int if name in INT_OPTIONS else float), (name, type(kept))
    assert kept == (int(value) if name in INT_OPTIONS else float(value))
    env.reset(seed=0)
    obs, reward, *_ = env.step(np.full(env.action_space.shape, 1.2))
    assert math.isfinite(reward) and env.observation_space.contains(obs)
    env.close()


VECTOR_CASES = [c for c in ALL_CASES if c.values[0] not in ("width", "height", "randomize")] + _cases(
    VECTOR_INT_OPTIONS, INT_DTYPES
)


@pytest.mark.parametrize(("name", "dtype"), VECTOR_CASES)
def test_vector_env_keeps_python_numbers(name: str, dtype: type) -> None:
    """The same on the batched vector env (its own num_envs and nthread too; it neither renders nor randomises)."""
    value = _value(dtype, {**INT_OPTIONS, **REAL_OPTIONS, **VECTOR_INT_OPTIONS}[name])
    options: dict[str, Any] = {"num_envs": 2, "steps": 300, name: value}
    envs = gym.make_vec("OscId-1dof", **options)
    vec = envs.unwrapped
    kept = _stored(vec, name) if name in VECTOR_INT_OPTIONS else _stored(vec.env, name)
    assert type(kept) is (float if name in REAL_OPTIONS else int), (name, type(kept))
    envs.reset(seed=0)
    obs, reward, *_ = envs.step(np.full(envs.action_space.shape, 1.2))
    assert np.all(np.isfinite(reward)) and envs.observation_space.contains(obs)
    envs.close()
