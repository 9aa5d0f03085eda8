"""The plant: a planar n-link chain standing upright in the vertical x-z plane.

`ChainParams` holds the link parameters (docs/method.md section 2) and checks them;
`make_model` is the one pure function that turns them into MJCF. Hinges turn
about +y, so a joint rotated by +q tips its link toward +x and a link's
direction is (sin theta, cos theta) in (x, z). q = 0 is upright.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from osc_env.core.checks import as_real_array, check_int, check_real, show

GRAVITY = 9.81
#: The most links a chain may have (the generated compensator grows with n^2; 32 links build in ~3 s).
MAX_LINKS = 64

#: MuJoCo integrators by the names users pass.
INTEGRATORS: dict[str, int] = {
    "euler": int(mujoco.mjtIntegrator.mjINT_EULER),
    "rk4": int(mujoco.mjtIntegrator.mjINT_RK4),
    "implicit": int(mujoco.mjtIntegrator.mjINT_IMPLICIT),
    "implicitfast": int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST),
}


def _as_positive_vector(
    name: str, value: float | Sequence[float] | np.ndarray, n: int, *, allow_zero: bool
) -> np.ndarray:
    """Broadcast a scalar or length-n sequence to a finite (n,) float array."""
    arr = as_real_array(name, value, what=f"a number or a sequence of {n} numbers")
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries (one per link), got shape {arr.shape}: {show(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {show(arr.tolist())}")
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be {kind}, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class ChainParams:
    """Link parameters of an n-link chain, each an (n,) array.

    Attributes:
        lengths: l_k, joint k to joint k+1 (m).
        masses: m_k (kg).
        coms: c_k, centre of mass distance from joint k along the link (m).
        inertias: I_k, rotational inertia about the centre of mass, y axis (kg m^2).
    """

    lengths: np.ndarray
    masses: np.ndarray
    coms: np.ndarray
    inertias: np.ndarray

    @property
    def n(self) -> int:
        return len(self.lengths)

    @classmethod
    def make(
        cls,
        n_links: int = 3,
        *,
        lengths: float | Sequence[float] | np.ndarray | None = None,
        masses: float | Sequence[float] | np.ndarray | None = None,
        coms: float | Sequence[float] | np.ndarray | None = None,
        inertias: float | Sequence[float] | np.ndarray | None = None,
    ) -> ChainParams:
        """Build and check the parameters; unset ones take the paper's defaults.

        Defaults: l = 1 m, m = 1 kg, slender rod (c = l / 2, I = m l^2 / 12),
        the rod values computed from the given lengths and masses.
        """
        n = check_int("n_links", n_links, low=1, high=MAX_LINKS)
        l_arr = _as_positive_vector("lengths", 1.0 if lengths is None else lengths, n, allow_zero=False)
        m_arr = _as_positive_vector("masses", 1.0 if masses is None else masses, n, allow_zero=False)
        c_arr = _as_positive_vector("coms", l_arr / 2 if coms is None else coms, n, allow_zero=True)
        i_arr = _as_positive_vector(
            "inertias", m_arr * l_arr**2 / 12 if inertias is None else inertias, n, allow_zero=False
        )
        # phi_n = m_n c_n is the last link's whole gravity parameter (no mass beyond it): with its centre
        # of mass on its joint, f_g[n] and f_c[n] scale zero and the action cannot identify anything there.
        if not c_arr[-1] > 1e-9 * l_arr[-1]:
            raise ValueError(
                f"coms: the last link's centre of mass must lie off its joint (c_{n} > 0), got {show(c_arr.tolist())}:"
                f" with c_{n} = 0 the factors f_g{n}" + (f" and f_c{n}" if n > 1 else "") + " have no effect"
            )
        return cls(l_arr, m_arr, c_arr, i_arr)

    def as_dict(self) -> dict[str, list[float]]:
        return {
            "lengths": self.lengths.tolist(),
            "masses": self.masses.tolist(),
            "coms": self.coms.tolist(),
            "inertias": self.inertias.tolist(),
        }


def make_model(
    params: ChainParams,
    *,
    timestep: float = 1 / 60,
    integrator: str = "euler",
    damping: float = 0.0,
    frictionloss: float = 0.0,
    torque_limit: float | None = None,
) -> str:
    """MJCF text of the chain: bodies `link{k}`, joints `joint{k}`, motors `motor{k}`.

    Every body has an explicit `<inertial>` and geoms carry no mass
    (`inertiafromgeom="false"`, no collisions), so the drawing never changes
    the dynamics. Motors are direct-torque actuators (gear 1), unlimited
    unless `torque_limit` (N m) clamps them. The world holds a floor, a
    sky box and a light for the frames: massless, without contacts. Joints get viscous `damping`
    (N m s / rad) and Coulomb `frictionloss` (N m), zero by default. MuJoCo's
    automatic reset on a diverging state is disabled, so a blow-up shows as a
    non-finite state (a fall) and never as a silent restart.
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; choose one of {sorted(INTEGRATORS)}")
    check_real("timestep", timestep, low=0.0, low_open=True, unit=" s")
    check_real("damping", damping, low=0.0, unit=" N m s/rad")
    check_real("frictionloss", frictionloss, low=0.0, unit=" N m")
    if torque_limit is not None:
        check_real("torque_limit", torque_limit, low=0.0, low_open=True, unit=" N m (or None)")
    mj_name = {"euler": "Euler", "rk4": "RK4", "implicit": "implicit", "implicitfast": "implicitfast"}
    total = float(np.sum(params.lengths))
    radius = 0.03 * total / params.n
    bodies = ""
    closing = ""
    for k in range(params.n):
        pos = "0 0 0" if k == 0 else f"0 0 {float(params.lengths[k - 1])!r}"
        inertia = float(params.inertias[k])
        bodies += (
            f'<body name="link{k + 1}" pos="{pos}">'
            f'<joint name="joint{k + 1}" type="hinge" axis="0 1 0" damping="{float(damping)!r}" '
            f'frictionloss="{float(frictionloss)!r}"/>'
            f'<inertial pos="0 0 {float(params.coms[k])!r}" mass="{float(params.masses[k])!r}" '
            f'diaginertia="{inertia!r} {inertia!r} {inertia!r}"/>'
            f'<geom name="rod{k + 1}" type="capsule" fromto="0 0 0 0 0 {float(params.lengths[k])!r}" '
            f'size="{radius!r}" rgba="{0.2 + 0.6 * k / max(params.n - 1, 1):.3f} 0.4 0.8 1"/>'
        )
        closing += "</body>"
    limit = "" if torque_limit is None else f' ctrllimited="true" ctrlrange="{-torque_limit!r} {torque_limit!r}"'
    motors = "".join(f'<motor name="motor{k + 1}" joint="joint{k + 1}" gear="1"{limit}/>' for k in range(params.n))
    return f"""<mujoco model="oscid_chain_{params.n}">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{timestep!r}" integrator="{mj_name[integrator]}" gravity="0 0 {-GRAVITY!r}">
    <flag contact="disable" autoreset="disable"/>
  </option>
  <visual>
    <global offwidth="1024" offheight="1024"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.85" rgb2="0.08 0.1 0.15"
             width="64" height="64"/>
    <texture name="checker" type="2d" builtin="checker" rgb1="0.22 0.25 0.28" rgb2="0.32 0.35 0.38"
             mark="edge" markrgb="0.45 0.48 0.5" width="64" height="64"/>
    <material name="floor" texture="checker" texrepeat="6 6" reflectance="0.05"/>
  </asset>
  <worldbody>
    <light name="top" pos="0 -2 {2 * total!r}" dir="0 0.5 -1" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" type="plane" size="{2 * total!r} {2 * total!r} 0.05" pos="0 0 {-2 * radius!r}"
          material="floor" contype="0" conaffinity="0"/>
    <camera name="side" pos="0 {-1.9 * total!r} {0.3 * total!r}" xyaxes="1 0 0 0 0 1"/>
    <geom name="base" type="box" size="{2 * radius!r} {2 * radius!r} {radius!r}" pos="0 0 {-radius!r}"
          rgba="0.3 0.3 0.3 1"/>
    {bodies}{closing}
  </worldbody>
  <actuator>{motors}</actuator>
</mujoco>
"""


def load_model(params: ChainParams, **options: float | str | None) -> mujoco.MjModel:
    """Compile `make_model(params, **options)` into an `MjModel`."""
    return mujoco.MjModel.from_xml_string(make_model(params, **options))  # type: ignore[arg-type]
