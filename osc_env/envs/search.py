"""Learning to search: an episode is a whole identification session of K experiments."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from osc_env.chain.dynamics import Lumped, n_factors
from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import MAX_LINKS, ChainParams
from osc_env.core.checks import as_finite_array, check_int, check_real, show
from osc_env.plant.config import ExperimentConfig
from osc_env.plant.result import ExperimentResult

_CFG = ExperimentConfig()


#: The most experiments in one session (the observation keeps a running summary, the history grows with it).
MAX_SESSION = 100_000


def result_entries(result: ExperimentResult, steps: int) -> np.ndarray:
    """(2n + 3,) what the observation says of one experiment, unclipped.

    [fell, fraction of the horizon run, scaled mean frequency (0 if it fell),
    scaled per-joint frequencies (n), scaled per-joint amplitudes (n)]: the
    observation's indices n + 1 .. n + 3 and 3n + 8 .. 5n + 7. One source for
    the env and for whoever simulates sessions outside it (the learned
    searcher's training, `baselines/searcher_train.py`).
    """
    freq = np.asarray(result.frequency, dtype=float)
    head = [
        float(result.fell),
        result.steps_run / steps if result.fell else 1.0,
        0.0 if result.fell else math.tanh(float(np.mean(freq)) / 4.0),
    ]
    amp = np.asarray(result.amplitude, dtype=float) / (math.pi / 2)
    return np.concatenate([head, np.tanh(freq / 4.0), amp])


class OscIdSearchEnv(gym.Env):
    """A session of K natural-oscillation experiments on one unknown robot.

    ## Description

    Where `OscIdEnv` is one experiment on one fixed robot (a bandit whose
    answer a policy can memorise), this env asks for a *search procedure*.
    At reset a robot is drawn: every link mass is the nominal 1 kg times an
    independent factor uniform in [1 - mass_spread, 1 + mass_spread] (lengths
    1 m, slender rods, so centres of mass and inertias follow the masses).
    The agent knows only the nominal model (the paper's default chain) and
    chooses, K times in a row, the gravity factors of the compensation
    *relative to that nominal model*; each choice runs one full experiment
    (docs/method.md section 4) on the drawn robot. The optimum in the action's
    coordinates is therefore robot-specific,
    f*_a = phi_a(true) / phi_a(nominal), and not a constant a policy could
    memorise; converted back to the truth (`info["true_factors"]` =
    f_a * phi_a(nominal) / phi_a(true)) it is every factor = 1.0, as in
    every OscId env. Coriolis factors are held at 1 (the nominal couplings):
    they move neither the cliff nor the small-amplitude frequency
    (docs/method.md section 5).

    ## Action Space

    `Box(low, high, (n,), float64)`, default `[0.5, 2.5]`: the gravity
    factors `[f_g1 .. f_gn]` on the nominal model for the next experiment.

    | Index | Factor | Meaning                                       |
    |-------|--------|-----------------------------------------------|
    | a - 1 | f_g{a} | scales nominal phi_a in the gravity compensation |

    Actions outside the box or not finite raise `ValueError`.

    ## Observation Space

    `Box(-1, 1, (5n + 8,), float32)`. Factors are mapped to [-1, 1] over the
    action box; frequencies (rad/s) through `tanh(omega / 4)`; amplitudes
    (rad) divided by the fall window (pi / 2, what a fall reaches). The best
    standing and the closest fall together are the session's bracket (for
    1-DOF exactly bisection's [lo, hi]).

    | Index        | Observation                                                |
    |--------------|------------------------------------------------------------|
    | 0            | fraction of the session used, k / K                        |
    | 1 .. n       | last factors tried (scaled)                                |
    | n + 1        | last experiment fell (1) or stood (0); 0 at reset           |
    | n + 2        | fraction of the horizon the last experiment ran (1 if it stood) |
    | n + 3        | last mean frequency (scaled), 0 if it fell                  |
    | n + 4 .. 2n + 3 | best factors so far (scaled): the standing one with the lowest mean frequency; 0 if none |
    | 2n + 4       | its mean frequency (scaled)                                |
    | 2n + 5       | whether any experiment has stood yet (0 or 1)              |
    | 2n + 6 .. 3n + 5 | closest fall so far (scaled): the fallen one that ran longest; 0 if none |
    | 3n + 6       | its fraction of the horizon run                            |
    | 3n + 7       | whether any experiment has fallen yet (0 or 1)             |
    | 3n + 8 .. 4n + 7 | last per-joint frequencies (scaled), 0 where no event was seen |
    | 4n + 8 .. 5n + 7 | last per-joint peak amplitudes (scaled, clipped to 1)   |

    At reset, before any experiment, everything but index 0 is zero.

    ## Rewards

    Potential-based on the session's answer, minus a cost per fall. The
    answer after k experiments is the best standing factor vector (lowest
    mean frequency; the box's high corner before any stood); its error is
    e_k = max_a |true_factor_a - 1|. With the potential
    P_k = -log10(max(e_k, error_floor)), step k earns
    `P_k - P_{k-1} - fall_cost * fell_k`, so a session's return is
    P_K - P_0 minus fall_cost per fall: one decade of precision is worth
    1, a fall costs `fall_cost` (default 0.5). The truth is used only to
    compute the reward (privileged training signal); the observation never
    carries it.

    ## Starting State

    A robot drawn from `self.np_random` (seeded by `reset(seed=...)`),
    upright at rest; each experiment gives the default push (joint 1 at
    0.01 rad/s).

    ## Episode End

    Truncated after `session_length` experiments (`truncated=True`);
    `terminated` is always False (the session has no terminal success:
    precision can always improve).

    ## Info

    `true_factors` and `factors` of the last experiment, `fell`,
    `frequency`, `best_factors` (nominal coordinates), `best_true_factors`,
    `best_error` (e_k), `optimum` (f*), `masses` of the drawn robot,
    `experiments`, `falls`.

    ## Arguments

    `gym.make("OscIdSearch-1dof", **kwargs)`:

    | Argument       | Default | Meaning                                          |
    |----------------|---------|--------------------------------------------------|
    | n_links        | from id | number of links                                  |
    | session_length | 16      | K, experiments per episode                       |
    | mass_spread    | 0.3     | link masses uniform in nominal * [1 -+ spread]   |
    | low, high      | 0.5, 2.5| action box (scalar or per factor)                |
    | steps          | 5000    | steps per experiment                             |
    | timestep       | 1/60    | seconds per step                                 |
    | fall_cost      | 0.5     | reward lost per fall                             |
    | error_floor    | 1e-4    | precision below which the potential saturates    |
    | engine         | "mujoco"| "mujoco" or "compiled" (`osc_env.chain.compiled`, faster, same results to round-off) |

    ## Version History

    * v0: initial release (`OscIdSearch-1dof`, `-2dof`, `-3dof`); the per-joint
      frequencies and amplitudes (indices 3n + 8 on) and `engine` were added
      for the learned searcher (`baselines/searcher.py`).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        n_links: int = 1,
        *,
        session_length: int = 16,
        mass_spread: float = 0.3,
        low: float | Sequence[float] = 0.5,
        high: float | Sequence[float] = 2.5,
        steps: int = _CFG.steps,
        timestep: float = _CFG.timestep,
        fall_cost: float = 0.5,
        error_floor: float = 1e-4,
        engine: str = _CFG.engine,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"unknown render_mode {show(render_mode)}: a search session renders nothing; choose None")
        self.render_mode = None
        self.n_links = n = check_int("n_links", n_links, low=1, high=MAX_LINKS)
        k = session_length
        self.session_length = check_int("session_length", k, low=1, high=MAX_SESSION)
        spread = mass_spread
        self.mass_spread = check_real("mass_spread", spread, low=0.0, high=1.0, high_open=True, constraint="in [0, 1)")
        self.low = as_finite_array("low", low, (n,), what=f"a number or {n} gravity factors", broadcast=True)
        self.high = as_finite_array("high", high, (n,), what=f"a number or {n} gravity factors", broadcast=True)
        if not (
            np.all(np.isfinite(self.low))
            and np.all(np.isfinite(self.high))
            and np.all(self.low < self.high)
            and np.all(self.low > 0)
        ):
            raise ValueError(f"need 0 < low < high, finite, got low={self.low.tolist()} high={self.high.tolist()}")
        self.fall_cost = check_real("fall_cost", fall_cost, low=0.0, constraint="a non-negative finite number")
        self.error_floor = check_real(
            "error_floor", error_floor, low=0.0, low_open=True, constraint="a positive finite number"
        )
        self.config = ExperimentConfig(timestep=timestep, steps=steps, engine=engine)
        self.nominal = ChainParams.make(n)
        self.nominal_lumped = Lumped.of(self.nominal)
        self.action_space = spaces.Box(self.low, self.high, shape=(n,), dtype=np.float64)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(5 * n + 8,), dtype=np.float32)
        self.experiment: Experiment | None = None
        self.params: ChainParams | None = None
        self.optimum = np.ones(n)
        self._reset_session()

    def _reset_session(self) -> None:
        self.k = 0
        self.falls = 0
        self.last: tuple[np.ndarray, ExperimentResult] | None = None
        self.best: tuple[np.ndarray, float] | None = None
        self.closest_fall: tuple[np.ndarray, float] | None = None
        self.potential = self._potential(self.high.copy())

    def _scale(self, f: np.ndarray) -> np.ndarray:
        return 2.0 * (f - self.low) / (self.high - self.low) - 1.0

    @staticmethod
    def _freq(omega: float) -> float:
        return math.tanh(omega / 4.0)

    def true_factors(self, f: np.ndarray) -> np.ndarray:
        """(n,) gravity factors on the nominal model as factors relative to the drawn robot."""
        return np.asarray(f, dtype=float) / self.optimum

    def _potential(self, f: np.ndarray) -> float:
        err = float(np.max(np.abs(self.true_factors(f) - 1.0)))
        return -math.log10(max(err, self.error_floor))

    def draw_robot(self) -> ChainParams:
        """A robot with link masses nominal * U(1 - spread, 1 + spread), from `self.np_random`."""
        n = self.n_links
        scale = self.np_random.uniform(1 - self.mass_spread, 1 + self.mass_spread, n)
        return ChainParams.make(n, masses=self.nominal.masses * scale)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        self.params = self.draw_robot()
        self.experiment = Experiment(self.params, self.config)
        self.optimum = self.experiment.lumped.phi / self.nominal_lumped.phi
        self._reset_session()
        return self._observe(), {"optimum": self.optimum.copy(), "masses": self.params.masses.copy()}

    def full_factors(self, f: np.ndarray) -> np.ndarray:
        """The (2n - 1,) truth-relative factor vector the experiment runs for gravity factors `f`.

        Coriolis factors are the nominal couplings relative to the truth.
        """
        n = self.n_links
        out = np.empty(n_factors(n))
        out[:n] = self.true_factors(f)
        if self.experiment is None:
            raise RuntimeError("call reset() before full_factors()")
        true_h, nom_h = self.experiment.lumped.coupling, self.nominal_lumped.coupling
        for b in range(1, n):
            out[n + b - 1] = float(nom_h[0, b] / true_h[0, b])  # H_ab = l_a phi_b: one ratio per b
        return out

    def check_action(self, action: Any) -> np.ndarray:
        try:
            a = np.asarray(action, dtype=np.float64).reshape(self.action_space.shape)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be {self.n_links} gravity factors, got {action!r}") from exc
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        if np.any(a < self.low) or np.any(a > self.high):
            raise ValueError(f"action {a.tolist()} outside the box [{self.low.tolist()}, {self.high.tolist()}]")
        return a

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.experiment is None:
            raise RuntimeError("call reset() before step()")
        if self.k >= self.session_length:
            raise RuntimeError(f"session of {self.session_length} experiments is over; call reset()")
        f = self.check_action(action)
        result = self.experiment.run(self.full_factors(f))
        self.k += 1
        self.last = (f, result)
        omega = float(np.mean(result.frequency))
        if result.fell:
            self.falls += 1
            ran = result.steps_run / self.config.steps
            if self.closest_fall is None or ran > self.closest_fall[1]:
                self.closest_fall = (f.copy(), ran)
        elif self.best is None or omega < self.best[1]:
            self.best = (f.copy(), omega)
        answer = self.best[0] if self.best is not None else self.high
        potential = self._potential(answer)
        reward = potential - self.potential - self.fall_cost * float(result.fell)
        self.potential = potential
        truncated = self.k >= self.session_length
        result_masses = self.params.masses.copy() if self.params is not None else None
        info = {
            "factors": f.copy(),
            "true_factors": self.true_factors(f),
            "fell": bool(result.fell),
            "frequency": result.frequency.copy(),
            "best_factors": answer.copy(),
            "best_true_factors": self.true_factors(answer),
            "best_error": float(np.max(np.abs(self.true_factors(answer) - 1.0))),
            "optimum": self.optimum.copy(),
            "masses": result_masses,
            "experiments": self.k,
            "falls": self.falls,
        }
        return self._observe(), float(reward), False, bool(truncated), info

    def _observe(self) -> np.ndarray:
        n = self.n_links
        obs = np.zeros(5 * n + 8, dtype=np.float64)
        obs[0] = self.k / self.session_length
        if self.last is not None:
            f, r = self.last
            obs[1 : n + 1] = self._scale(f)
            entries = result_entries(r, self.config.steps)
            obs[n + 1 : n + 4] = entries[:3]
            obs[3 * n + 8 : 5 * n + 8] = entries[3:]
        if self.best is not None:
            obs[n + 4 : 2 * n + 4] = self._scale(self.best[0])
            obs[2 * n + 4] = self._freq(self.best[1])
            obs[2 * n + 5] = 1.0
        if self.closest_fall is not None:
            obs[2 * n + 6 : 3 * n + 6] = self._scale(self.closest_fall[0])
            obs[3 * n + 6] = self.closest_fall[1]
            obs[3 * n + 7] = 1.0
        return np.clip(obs, -1.0, 1.0).astype(np.float32)
