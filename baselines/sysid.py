"""MuJoCo's own identification (`mujoco.sysid`, the `mujoco[sysid]` extra) on the excitation data.

`mujoco.sysid` is simulation-error identification: it recompiles an
`MjSpec` with candidate parameters, rolls the model out under the recorded
controls from recorded initial states (`mujoco.rollout`) and minimises the
difference to the recorded sensors with MuJoCo's own Levenberg-Marquardt
least squares (`mujoco.minimize.least_squares`, finite-difference Jacobian).

## Setup used here

- Data: the same excitation experiment as `baselines.least_squares`
  (computed-torque tracking of a sum of sines about upright, 5000 steps of
  1/60 s = 83.3 s by default, one experiment), with the rates recorded
  (`derivatives="simulator"`), so the angles and torques, and their noise,
  are those the least-squares baseline sees.
- Model: the nominal chain (slender rods with the known lengths) with
  `jointpos` and `jointvel` sensors added through `MjSpec`. The initial
  guess is the paper's 1 kg rods with masses (and so inertias) times
  `guess_scale` (default 1.25): the default env's robot *is* the paper's
  rods, and a fit started at the truth would be no test.
- Parameters, per link k: mass m_k (0.1 to 5 kg), centre of mass c_k (the
  body's `ipos` z, 0 to l_k) and rotational inertia I_k (`inertia`,
  isotropic, 1e-3 to 1 kg m^2), each written into the spec by a modifier.
- Multiple shooting: the upright chain is unstable open loop, so one rollout
  over 83 s under the recorded torques diverges for any wrong parameter.
  The recording is cut into segments of `segment` steps (default 30, 0.5 s;
  with 1 s segments a 2-DOF fit from the 1.25 guess stopped in a spurious
  local minimum, centre of mass and inertia on their bounds);
  each starts from its own recorded state, and all are residuals of one
  problem (`ModelSequences` with one sequence per segment).
- Conversion: the identified (m, c, I) go through `Lumped.of` to phi, H, J;
  factors = phi_est / phi_true (gravity) and the same scale fit as least
  squares for the couplings (`baselines.least_squares.to_factors`). Masses
  alone are not identifiable (e.g. m_n and m_{n-1} c_{n-1} only enter
  through phi_{n-1}); the lumped parameters are.

Failures: a non-finite optimum, or an end of MuJoCo's least squares other
than its convergence tests (norm(dx) < tol, norm(gradient) < tol) or
"insufficient reduction" (no step lowers the cost: the usual end on noisy
data), i.e. maximum iterations or a failed factorisation, raise
`RuntimeError`.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from baselines.least_squares import ExcitationStrategy, to_factors
from osc_env.chain.dynamics import Lumped
from osc_env.chain.excitation import ExcitationData
from osc_env.chain.robot import ChainParams, make_model
from osc_env.core.checks import check_int, check_real

#: Ends of `mujoco.minimize.least_squares` accepted as converged. "insufficient
#: reduction" is no step lowering the cost any more: with noisy data the usual
#: end at the minimum. Maximum iterations and a failed factorisation are not.
ACCEPTED = ("norm(dx) < tol.", "norm(gradient) < tol.", "insufficient reduction.")


def import_sysid() -> Any:
    """`mujoco.sysid`, or a RuntimeError saying which extra is missing."""
    import mujoco.sysid as sysid

    if not hasattr(sysid, "optimize"):  # the package swallows ModuleNotFoundError of its extras
        try:
            from mujoco.sysid._src import parameter  # noqa: F401
        except ModuleNotFoundError as exc:
            raise RuntimeError(
                f"mujoco.sysid needs the mujoco[sysid] extra ({exc}); "
                "install it with: pip install 'mujoco[sysid]' -c constraints.txt"
            ) from exc
        raise RuntimeError("mujoco.sysid is present but exports no optimize(); unsupported MuJoCo version")
    return sysid


def sysid_spec(params: ChainParams, *, timestep: float = 1 / 60, integrator: str = "euler") -> mujoco.MjSpec:
    """The chain's `MjSpec` with `q{k}` (jointpos) and `v{k}` (jointvel) sensors."""
    spec = mujoco.MjSpec.from_string(make_model(params, timestep=timestep, integrator=integrator))
    for kind, prefix in ((mujoco.mjtSensor.mjSENS_JOINTPOS, "q"), (mujoco.mjtSensor.mjSENS_JOINTVEL, "v")):
        for k in range(1, params.n + 1):
            spec.add_sensor(name=f"{prefix}{k}", type=kind, objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=f"joint{k}")
    return spec


def _setter(body: str, attribute: str) -> Any:
    """A `mujoco.sysid` modifier writing a scalar parameter into `body`'s inertial.

    mass -> `mass`; ipos -> centre of mass at (0, 0, value) along the link;
    inertia -> isotropic diagonal inertia (value, value, value).
    """

    def modify(spec: mujoco.MjSpec, param: Any) -> None:
        v = float(param.value[0])
        target = spec.body(body)
        if attribute == "mass":
            target.mass = v
        elif attribute == "ipos":
            target.ipos = [0.0, 0.0, v]
        else:
            target.inertia = [v, v, v]

    return modify


@dataclass(frozen=True)
class SysidEstimate:
    """What `mujoco.sysid` identified.

    Attributes:
        masses, coms, inertias: (n,) identified link parameters.
        lumped: their lumped parameters.
        factors: (2n - 1,) estimate / truth.
        cost: final sum of squared residuals.
        iterations: optimiser iterations.
        segments: number of shooting segments.
        seconds: wall time of the optimisation.
        status: how the optimiser ended (one of `ACCEPTED`).
    """

    masses: np.ndarray
    coms: np.ndarray
    inertias: np.ndarray
    lumped: Lumped
    factors: np.ndarray
    cost: float
    iterations: int
    segments: int
    seconds: float
    status: str = ""


def identify_sysid(
    data: ExcitationData,
    truth: Lumped,
    *,
    lengths: np.ndarray,
    segment: int = 30,
    max_iters: int = 100,
    guess_scale: float = 1.25,
    nthread: int | None = None,
    verbose: bool = False,
) -> SysidEstimate:
    """Identify masses, centres of mass and inertias with `mujoco.sysid` from excitation data.

    Args:
        data: the excitation recorded with `derivatives="simulator"` (raw q,
            qdot and tau at every step).
        truth: the true lumped parameters (only to express the estimate as factors).
        lengths: (n,) the known link lengths (m).
        segment: steps per shooting segment (>= 2).
        max_iters: optimiser iteration limit.
        guess_scale: initial masses are 1 kg times this (inertias follow as rods).
        nthread: rollout threads (None: `mujoco.sysid`'s own default).
        verbose: print the optimiser's iterations.

    Raises:
        ValueError: data without raw rates, or a bad segment length.
        RuntimeError: the optimiser did not converge or returned non-finite values.
    """
    sysid = import_sysid()
    if data.source != "simulator":
        raise ValueError(f"mujoco.sysid needs the recorded rates (derivatives='simulator'), got {data.source!r}")
    check_int("segment", segment, low=2, unit=" steps")
    n = data.q.shape[1]
    lengths = np.asarray(lengths, dtype=float)
    check_real(
        "guess_scale",
        guess_scale,
        low=0.1,
        high=5.0,
        low_open=True,
        high_open=True,
        constraint="in (0.1, 5) (initial masses in kg)",
    )
    nominal = ChainParams.make(n, lengths=lengths, masses=float(guess_scale))
    dt = data.timestep
    spec = sysid_spec(nominal, timestep=dt)
    model = spec.compile()
    starts = range(0, data.q.shape[0] - segment + 1, segment)
    if len(starts) == 0:
        raise ValueError(f"excitation of {data.q.shape[0]} samples is shorter than one segment ({segment})")
    inits, controls, sensors, names = [], [], [], []
    for s, k0 in enumerate(starts):
        sl = slice(k0, k0 + segment)
        inits.append(sysid.create_initial_state(model, data.q[k0], data.qdot[k0]))
        controls.append(sysid.TimeSeries(np.arange(segment) * dt, data.tau[sl]))
        # A rollout's sensor row i is read before step i and stamped with the time after it.
        sensors.append(
            sysid.TimeSeries.from_names(np.arange(1, segment + 1) * dt, np.hstack([data.q[sl], data.qdot[sl]]), model)
        )
        names.append(f"segment{s}")
    sequences = sysid.ModelSequences("oscid_chain", spec, names, inits, controls, sensors)
    params = sysid.ParameterDict()
    for k in range(n):
        body, length = f"link{k + 1}", float(lengths[k])
        params.add(
            sysid.Parameter(
                f"{body}_mass",
                nominal=float(nominal.masses[k]),
                min_value=0.1,
                max_value=5.0,
                modifier=_setter(body, "mass"),
            )
        )
        params.add(
            sysid.Parameter(
                f"{body}_com", nominal=length / 2, min_value=0.0, max_value=length, modifier=_setter(body, "ipos")
            )
        )
        params.add(
            sysid.Parameter(
                f"{body}_inertia",
                nominal=float(nominal.inertias[k]),
                min_value=1e-3,
                max_value=1.0,
                modifier=_setter(body, "inertia"),
            )
        )
    kwargs: dict[str, Any] = {"models_sequences": [sequences]}
    if nthread is not None:
        kwargs["n_threads"] = int(nthread)
    residual_fn = sysid.build_residual_fn(**kwargs)
    start = time.time()
    out = io.StringIO()
    opt, result = sysid.optimize(
        initial_params=params,
        residual_fn=residual_fn,
        optimizer="mujoco",
        verbose=False,
        max_iters=max_iters,
        output=out,
    )
    seconds = time.time() - start
    log = out.getvalue()
    if verbose:
        print(log)
    iterations = len(result.extras.get("objective", []))
    x = np.asarray(result.x, dtype=float)
    if not np.all(np.isfinite(x)):
        raise RuntimeError(f"mujoco.sysid returned non-finite parameters {x.tolist()}")
    ended = [line for line in log.splitlines() if line.startswith("Terminated")]
    status = next((a for a in ACCEPTED if ended and a in ended[-1]), None)
    if status is None:
        raise RuntimeError(f"mujoco.sysid did not converge: {ended[-1] if ended else 'no termination message'}")
    lo, hi = params.get_bounds()
    span = np.asarray(hi) - np.asarray(lo)
    on_bound = (x - lo <= 1e-6 * span) | (hi - x <= 1e-6 * span)
    if np.any(on_bound):
        names_x = [f"link{k + 1}_{a}" for k in range(n) for a in ("mass", "com", "inertia")]
        bad = {names_x[i]: float(x[i]) for i in np.flatnonzero(on_bound)}
        raise RuntimeError(
            f"mujoco.sysid ended on a parameter bound {bad}: a spurious local minimum of the simulation error, "
            f"not an estimate; try shorter segments (segment={segment}) or another guess_scale ({guess_scale})"
        )
    masses = np.array([float(opt[f"link{k + 1}_mass"].value[0]) for k in range(n)])
    coms = np.array([float(opt[f"link{k + 1}_com"].value[0]) for k in range(n)])
    inertias = np.array([float(opt[f"link{k + 1}_inertia"].value[0]) for k in range(n)])
    est = Lumped.of(ChainParams.make(n, lengths=lengths, masses=masses, coms=coms, inertias=inertias), g=truth.g)
    residuals, _, _ = residual_fn(x, opt)
    cost = float(sum(np.sum(np.square(r)) for r in residuals))
    return SysidEstimate(
        masses, coms, inertias, est, to_factors(est, truth), cost, iterations, len(names), seconds, status
    )


class MujocoSysidStrategy(ExcitationStrategy):
    """`mujoco.sysid` as a strategy: one excitation run, one simulation-error fit.

    Accounting as `ExcitationStrategy` (and `least-squares`). Options
    (keyword, besides those of `ExcitationStrategy`):
        segment: shooting segment length in steps (default 30).
        guess_scale: initial guess, 1 kg rods with masses times this (1.25).
        max_iters: optimiser iterations (default 100).
    """

    def __init__(self, *, segment: int = 30, max_iters: int = 100, guess_scale: float = 1.25, **kwargs: Any) -> None:
        self.segment = segment
        self.max_iters = int(max_iters)
        self.guess_scale = float(guess_scale)
        super().__init__(**kwargs)

    def excitation_options(self) -> dict[str, Any]:
        return {"derivatives": "simulator"}

    def identify_from(self, data: ExcitationData, objective: Any) -> SysidEstimate:
        exp = objective.experiment
        return identify_sysid(
            data,
            exp.lumped,
            lengths=exp.params.lengths,
            segment=self.segment,
            max_iters=self.max_iters,
            guess_scale=self.guess_scale,
            nthread=getattr(objective, "nthread", None),
        )
