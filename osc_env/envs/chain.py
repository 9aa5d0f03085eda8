"""The planar chain's Gymnasium environment: one natural-oscillation experiment per episode."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import ChainParams
from osc_env.envs.base import OscIdBaseEnv, with_shared_options
from osc_env.plant.protocol import FACTOR_HIGH, FACTOR_LOW

__all__ = ["FACTOR_HIGH", "FACTOR_LOW", "PAPER_NAMES", "OscIdEnv"]

#: The paper's factor names, by number of links, in our action order.
PAPER_NAMES: dict[int, list[str]] = {
    1: ["f_m"],
    2: ["f_m2", "f_m3", "f_m1"],
    3: ["f_m1", "f_m2", "f_m3", "f_m5", "f_m4"],
}


class OscIdEnv(OscIdBaseEnv[Experiment]):
    """Identify a chain's mass factors by minimising its natural oscillation.

    ## Description

    A planar n-link arm stands upright (an inverted pendulum) in the vertical
    x-z plane, torque-controlled at every hinge. The action is a vector of
    *mass factors* that scale the lumped parameters of a closed-form model;
    the episode sends each joint the compensation that this model says cancels
    gravity and the Coriolis/centrifugal forces, gives the arm a small push
    and lets it run for `steps` steps. Factors above the truth make the arm
    oscillate about upright (larger error, higher frequency); a gravity
    factor below the truth makes it fall. With factors relative to the true
    robot, the optimum is every factor = 1.0: the lowest frequency that does
    not fall. Implements Jamisola & Dadios (2009), see docs/method.md.

    ## Action Space

    `Box(0.5, 2.5, (2n - 1,), float64)`, order `[f_g1 .. f_gn, f_c2 .. f_cn]`.
    f_g[a] scales phi_a = m_a c_a + l_a M_a (link a's gravity parameter);
    f_c[b] scales the couplings H_ab = l_a phi_b with links a < b (the
    Coriolis/centrifugal terms). float64 keeps a resolution far below 1e-7.

    | Index | Factor | Meaning                             | 1-DOF paper | 2-DOF paper | 3-DOF paper |
    |-------|--------|-------------------------------------|-------------|-------------|-------------|
    | 0     | f_g1   | gravity parameter of link 1         | f_m         | f_m2        | f_m1        |
    | 1     | f_g2   | gravity parameter of link 2         |             | f_m3        | f_m2        |
    | 2     | f_g3   | gravity parameter of link 3         |             |             | f_m3        |
    | n     | f_c2   | coupling of link 2 to link 1 (H_12) |             | f_m1        | f_m5        |
    | n + 1 | f_c3   | coupling of link 3 to 1, 2          |             |             | f_m4        |

    (For 2-DOF the indices are f_g1 = 0, f_g2 = 1, f_c2 = 2; for 3-DOF f_g1..3 =
    0..2, f_c2 = 3, f_c3 = 4.) Actions outside the box, of the wrong shape or
    not finite raise `ValueError`.

    ## Observation Space

    `Box(float32, (3n + 2,))`, the measurement of the last experiment:

    | Index       | Observation                                        | Bounds        |
    |-------------|----------------------------------------------------|---------------|
    | 0 .. n-1    | per-joint frequency (rad/s), quarter-period events | [0, pi / dt]  |
    | n .. 2n-1   | per-joint periods (half the sign changes of q)     | [0, steps]    |
    | 2n .. 3n-1  | per-joint peak amplitude abs(q) (rad)              | [0, 2 pi]     |
    | 3n          | fell (0 or 1)                                      | [0, 1]        |
    | 3n + 1      | fraction of the horizon run before the fall, 1 if it stood | [0, 1] |

    At reset, before any experiment, the observation is all zeros.

    ## Rewards

    Standing: `-mean(frequency)` over joints (the paper watched link 1; for
    a modal oscillation every joint has the same frequency). Fallen:
    `-fall_penalty * (2 - fall_step / steps)`, in [-2 P, -P), so an earlier
    fall is worse and the infeasible side still has a slope. Always finite.

    ## Starting State

    Upright (q = 0) at rest; the push sets the initial joint velocities
    (default joint 1 at 0.01 rad/s). Nothing is random in the default env.
    With `randomize > 0` each reset draws a new true robot from
    `self.np_random` (the factors stay relative to it, so the optimum stays
    1.0; `info["true_params"]` reports it). With sensor noise each step draws
    the noise seed from `self.np_random`. Realism options are described in
    `ExperimentConfig`: the controller and the measurement see the noisy,
    delayed readings; the fall rule reads the true state.

    ## Episode End

    One step: `step(action)` runs the whole experiment and returns
    `terminated=True`. `truncated` is always False. The chain has fallen
    once an absolute link angle (the sum of the joint angles up to it)
    leaves [-fall_window, fall_window] ("window"), or once a rate stops
    being finite or MuJoCo warns of a value NaN or beyond 1e10
    ("nonfinite", which wins when both hold at the same step), both read on
    the true state; `info["fall_reason"]` says which, the same in every
    engine (`osc_env.chain.batch.FALL_REASONS`).

    ## Info

    From `step`: `periods`, `frequency`, `below_one_period`, `amplitude` (each
    (n,)), `fell`, `fall_step` (the 1-based step of the fall, 0 when it stood: an int
    either way, so that vector envs can batch it), `steps_run`, `factors`,
    `factor_error` (f - 1 per factor), `max_gravity_error` (max abs(f_g - 1)),
    `linear_frequency` (linear-theory modal frequencies for the action,
    rad/s, 0 for unstable modes), `true_params`, `fall_reason` ("window",
    "nonfinite", or None when it stood); with `record=True` also
    `qpos` and `qvel`, the joint readings the sensors saw, (T + 1, n) up to
    the fall.

    `env.unwrapped.experiment` (read-only) is the experiment of the current
    true robot, for running batches outside `step`.

    ## Arguments

    `gym.make("OscId-3dof", **kwargs)`; the defaults are `ExperimentConfig`'s
    (`inspect.signature(OscIdEnv)` shows them). An unknown option is a
    `TypeError` naming it.

    | Argument      | Default         | Meaning                                               |
    |---------------|-----------------|-------------------------------------------------------|
    | n_links       | from the id     | number of links (any n >= 1)                          |
    | lengths       | 1.0             | l_k (m), scalar or one per link                       |
    | masses        | 1.0             | m_k (kg)                                              |
    | coms          | l / 2           | c_k, centre of mass from joint k (m)                  |
    | inertias      | m l^2 / 12      | I_k about the centre of mass (kg m^2)                 |
    | timestep      | 1/60            | seconds per step                                      |
    | steps         | 5000            | steps per experiment                                  |
    | integrator    | "euler"         | "euler" (semi-implicit), "rk4", "implicit", "implicitfast" |
    | fall_window   | pi / 2          | fall when an absolute link angle leaves +-window (rad) |
    | push          | [0.01, 0, ...]  | initial joint velocities (rad/s)                      |
    | tip_impulse   | None            | (x, z) impulse at the tip (N s), instead of `push`     |
    | fall_penalty  | 100.0           | P in the fall reward                                  |
    | damping       | None            | viscous joint damping (N m s / rad), one number; None: 0 |
    | frictionloss  | None            | Coulomb joint friction (N m), one number; None: 0     |
    | torque_limit  | None            | motor torque limit (N m); None: unlimited             |
    | angle_noise   | 0.0             | std of joint-angle reading noise (rad), seeded        |
    | rate_noise    | 0.0             | std of joint-rate reading noise (rad/s), seeded       |
    | torque_noise  | 0.0             | std of noise on every applied torque (N m), seeded    |
    | delay         | 0               | control delay (steps, < steps, <= 1000); see docs/method.md section 6 |
    | hysteresis    | 3.0             | crossing band in noise std (at least the motion floor, `plant.measure`) |
    | engine        | "mujoco"        | "mujoco" (the reference) or "compiled" (`osc_env.chain.compiled`, faster) |
    | substeps      | 1               | 1 only: the chain steps once per reading (the arm envs take more) |
    | randomize     | 0.0             | r: each reset draws masses, lengths, coms within +-r of nominal |
    | record        | False           | put the readings `qpos`, `qvel` ((T+1, n), up to the fall) in `step`'s info |
    | render_mode   | None            | "rgb_array" for MuJoCo frames ("human" is refused)    |
    | width, height | 480, 480        | frame size                                            |

    ## Version History

    * v0: initial release (`OscId-1dof`, `OscId-2dof`, `OscId-3dof`), with
      the realism options (friction, damping, torque limit, sensor noise,
      delay, randomised robots).
    """

    @with_shared_options
    def __init__(
        self,
        n_links: int = 3,
        *,
        lengths: float | Sequence[float] | None = None,
        masses: float | Sequence[float] | None = None,
        coms: float | Sequence[float] | None = None,
        inertias: float | Sequence[float] | None = None,
        push: Sequence[float] | None = None,
        tip_impulse: Sequence[float] | None = None,
        shared: Mapping[str, Any],
    ) -> None:
        self._setup(shared)
        self.nominal = ChainParams.make(n_links, lengths=lengths, masses=masses, coms=coms, inertias=inertias)
        self._rod_inertia = inertias is None
        self._push: Sequence[float] | None = push
        self._impulse = tip_impulse
        if self._push is not None and self._impulse is not None:
            raise ValueError("give either push or tip_impulse, not both")
        self._set_plant(self._plant(self.nominal))
        self._make_spaces()

    def _plant(self, params: ChainParams) -> Experiment:
        """The experiment of the true robot `params`, with this env's push."""
        exp = Experiment(params, self.config, push=self._push)
        exp.check_horizon()  # a horizon that resolves no cliff is refused, as the arm env does
        if self._impulse is not None:
            exp.push = exp.tip_impulse_push(self._impulse)
        return exp

    @property
    def params(self) -> ChainParams:
        """The current true robot."""
        return self.experiment.params

    def draw_plant(self) -> Experiment:
        """The experiment of a true robot drawn around the nominal one from `self.np_random`.

        Masses, lengths and centres of mass (as a fraction of the length) are
        each scaled by an independent uniform draw in [1 - r, 1 + r]; the
        inertias follow the rod formula m l^2 / 12 unless they were given,
        in which case they are scaled the same way.
        """
        return self._plant(self.draw_robot())

    def draw_robot(self) -> ChainParams:
        """A true robot drawn around the nominal one from `self.np_random` (see `draw_plant`)."""
        r, nom, n = self.randomize, self.nominal, self.nominal.n

        def scale() -> np.ndarray:
            return self.np_random.uniform(1 - r, 1 + r, n)

        lengths = nom.lengths * scale()
        masses = nom.masses * scale()
        coms = nom.coms / nom.lengths * lengths * scale()
        inertias = masses * lengths**2 / 12 if self._rod_inertia else nom.inertias * scale()
        return ChainParams.make(n, lengths=lengths, masses=masses, coms=coms, inertias=inertias)

    def rest_qpos(self) -> np.ndarray:
        """Upright: every joint at 0."""
        return np.zeros(self.nominal.n)
