"""Any serial arm as its authors ship it: an MJCF path or text, side branches locked, jointless bodies fused.

docs/method.md section 10. `load_mjcf` reads the model with MuJoCo's own
parser (`mujoco.MjSpec`, assets relative to the file) and turns it into the
serial chain of hinges the experiment needs, changing nothing of the
chain's dynamics:

- the joints named in `lock` (a gripper's fingers, any side branch) are held
  at their reference (the configuration the file describes, q = `ref`): the
  joints are removed, so their bodies become rigid parts of their parents;
- bodies without a joint (a hand or flange frame, a camera mount, a base on
  the world, and the locked bodies) are fused into their parents
  (`MjSpec.fuse_static`, which merges masses and inertias exactly); the
  loader checks that the fused model's `qfrc_bias` and mass matrix equal the
  unfused one's at random states;
- actuators (of any kind) and sensors are removed: the compensation is the
  only input, and sensors read nothing the experiment uses;
- the first keyframe is kept for the chain's joints (a start for the pose);
- a light is added where the model has none, and the offscreen buffer made
  as large as the envs' largest frame (drawing only).

What the experiment cannot honour is refused with one line naming the
element, never dropped in silence: a joint other than a hinge on the chain,
a branching chain (the message names `lock` and the joints to pass), joint
stiffness (springs), tendons and equality constraints (a weld to the world
among them) except those inside a locked branch, which are rigid there and
removed with it, `gravcomp` on a moving body, fluid forces (`density`,
`viscosity`, `wind`), plugins and flexes, and more than `MAX_JOINTS` joints.
MuJoCo's own errors reach the user whole. Damping, friction, the timestep and
the integrator are set by the experiment's config; contacts are off
(`osc_env.arm.experiment`).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import mujoco
import numpy as np

#: The most joints an arm may have: the per-step compensation and the gravity Jacobians grow with n^2 and n^3
#: (64 joints: 2.6e5 Jacobian entries per pose evaluation), and no serial arm comes near it.
MAX_JOINTS = 64
_OBJ = mujoco.mjtObj


def describe(model: mujoco.MjModel, obj: mujoco.mjtObj, index: int, kind: str) -> str:
    """`kind 'name'`, or `kind 3 (unnamed)` when the element has no name."""
    name = mujoco.mj_id2name(model, obj, int(index))
    return f"{kind} {name!r}" if name else f"{kind} {int(index)} (unnamed)"


def _joint(model: mujoco.MjModel, j: int) -> str:
    return describe(model, _OBJ.mjOBJ_JOINT, j, "joint")


def _body(model: mujoco.MjModel, b: int) -> str:
    return describe(model, _OBJ.mjOBJ_BODY, b, "body")


def _compile(spec: mujoco.MjSpec, given_text: bool) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as exc:
        hint = ""
        if given_text and "file" in str(exc).lower():
            hint = (
                " (the model was given as text: pass the MJCF file's path so that its assets load relative to it, "
                "or assets=<the folder its relative paths start from>)"
            )
        raise ValueError(f"MuJoCo could not compile the model: {exc}{hint}") from exc


def read_spec(model: str | Path, assets: str | Path | None = None) -> tuple[mujoco.MjSpec, bool]:
    """The `MjSpec` of an MJCF path or text, and whether it was text; `assets` is the folder text's paths start from."""
    text = str(model)
    given_text = text.lstrip().startswith("<")
    try:
        if given_text:
            spec = mujoco.MjSpec.from_string(text)
            if assets is not None:
                folder = Path(assets)
                if not folder.is_dir():
                    raise ValueError(
                        f"assets must be a folder (where the model's relative paths start), got {assets!r}"
                    )
                spec.modelfiledir = str(folder.resolve()) + "/"
        else:
            if not Path(text).is_file():
                raise ValueError(f"model must be an MJCF file path or MJCF text, got {text[:80]!r}")
            if assets is not None:
                raise ValueError("assets applies to MJCF text; a file's assets load relative to the file")
            spec = mujoco.MjSpec.from_file(text)
    except ValueError as exc:
        if "model must be" in str(exc) or "assets" in str(exc):
            raise
        raise ValueError(f"MuJoCo could not read the model: {exc}") from exc
    return spec, given_text


def load_mjcf(
    model: str | Path | mujoco.MjModel, *, lock: Iterable[str] | None = (), assets: str | Path | None = None
) -> mujoco.MjModel:
    """The serial hinge chain of an MJCF path or text (module docstring), or a model as is.

    Args:
        model: an MJCF file path, MJCF text, or a compiled `MjModel` (returned
            unchanged: it cannot be fused or locked, `check_serial_hinge_chain`
            judges it).
        lock: names of joints to hold at their reference (side branches); None locks none.
        assets: for MJCF text, the folder its relative asset paths start from.
    """
    try:
        locks = [] if lock is None else [lock] if isinstance(lock, str) else list(lock)
    except TypeError:
        raise ValueError(f"lock must be a joint name or a list of joint names (or None: none), got {lock!r}") from None
    if isinstance(model, mujoco.MjModel):
        if locks or assets is not None:
            raise ValueError("lock and assets need the MJCF path or text, not a compiled MjModel")
        return model
    spec, given_text = read_spec(model, assets)
    original = _compile(spec, given_text)
    locked = _lock_ids(original, locks)
    chain = _serial_chain(original, locked)
    carrier = _carriers(original, chain)
    _refuse(original, chain, carrier)
    drop_tendons = _internal_tendons(original, locked, carrier)
    drop_eqs = _internal_equalities(original, locked, carrier)
    key = np.array(original.key_qpos[0, original.jnt_qposadr[chain]]) if original.nkey else None
    key_name = mujoco.mj_id2name(original, _OBJ.mjOBJ_KEY, 0) if original.nkey else None
    # Element ids shift as elements are deleted: choose them all first.
    doomed = [j for j in spec.joints if j.id in locked]
    doomed += [t for t in spec.tendons if t.id in drop_tendons] + [e for e in spec.equalities if e.id in drop_eqs]
    for el in list(spec.actuators) + list(spec.sensors) + list(spec.keys) + doomed:
        spec.delete(el)
    if key is not None:
        spec.add_key(name=key_name or "", qpos=key.tolist())
    _visuals(spec, original)
    unfused = _compile(spec.copy(), given_text)
    spec.fuse_static()
    fused = _compile(spec, given_text)
    _check_fused(unfused, fused)
    return fused


#: The largest frame the envs draw (pixels a side): the offscreen buffer is at least this big.
FRAME = 1024


def _visuals(spec: mujoco.MjSpec, model: mujoco.MjModel) -> None:
    """What drawing needs and the physics never reads: a light where the model has none (a directional one from
    above, `osc_env.arm.view`), and an offscreen buffer as large as the envs' largest frame."""
    if model.nlight == 0:
        light = spec.worldbody.add_light()
        light.name, light.type = "oscid_light", mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        light.pos, light.dir, light.diffuse = [0.0, 0.0, 3.0], [0.3, 0.3, -1.0], [0.8, 0.8, 0.8]
    g = spec.visual.global_
    g.offwidth, g.offheight = max(g.offwidth, FRAME), max(g.offheight, FRAME)


def _lock_ids(model: mujoco.MjModel, names: list[str]) -> set[int]:
    ids = set()
    for name in names:
        if not isinstance(name, str):
            raise ValueError(f"lock must name joints (strings), got {name!r}")
        j = mujoco.mj_name2id(model, _OBJ.mjOBJ_JOINT, name)
        if j < 0:
            raise ValueError(f"lock names joint {name!r}, which the model does not have")
        ids.add(int(j))
    return ids


def _subtree_joints(model: mujoco.MjModel, root: int, moving: dict[int, int]) -> list[int]:
    out = []
    for b in range(root, model.nbody):
        x = b
        while x > root:
            x = int(model.body_parentid[x])
        if x == root and b in moving:
            out.append(moving[b])
    return out


def _serial_chain(model: mujoco.MjModel, locked: set[int]) -> list[int]:
    """The unlocked joints, base outward, checked to be one hinge per body on a path from the world."""
    free = [j for j in range(model.njnt) if j not in locked]
    if not free:
        raise ValueError("the model has no joints (or all are locked): need a serial chain of hinge joints")
    if len(free) > MAX_JOINTS:
        raise ValueError(f"the arm has {len(free)} joints; at most {MAX_JOINTS} are supported (see MAX_JOINTS)")
    kinds = {0: "free", 1: "ball", 2: "slide"}
    moving: dict[int, int] = {}
    for j in free:
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(
                f"{_joint(model, j)} is a {kinds[int(model.jnt_type[j])]} joint, not a hinge: only hinges can be "
                "identified (if it is on a side branch such as a gripper, hold it with lock=[...])"
            )
        b = int(model.jnt_bodyid[j])
        if b in moving:
            raise ValueError(f"{_body(model, b)} carries several joints: only one hinge per body is supported")
        moving[b] = j
    above: dict[int, int] = {}  # body -> its nearest moving ancestor (0: the world)
    children: dict[int, list[int]] = {}
    for b in moving:
        a = int(model.body_parentid[b])
        while a != 0 and a not in moving:
            a = int(model.body_parentid[a])
        above[b] = a
        children.setdefault(a, []).append(b)
    for a, kids in children.items():
        if len(kids) > 1:
            branches = sorted((_subtree_joints(model, k, moving) for k in kids), key=len, reverse=True)
            # The side branches are all but the longest; single joints that tie (a gripper's fingers) are all side.
            side = branches if len(branches[0]) == len(branches[1]) == 1 else branches[1:]
            names = [mujoco.mj_id2name(model, _OBJ.mjOBJ_JOINT, j) or f"joint {j} (unnamed)" for s in side for j in s]
            where = "the world" if a == 0 else _body(model, a)
            raise ValueError(
                f"the arm branches below {where}: {len(kids)} branches move, with joints "
                f"{[[mujoco.mj_id2name(model, _OBJ.mjOBJ_JOINT, j) for j in s] for s in branches]}; "
                f"hold the side branches at their reference with lock={names}"
            )
    return sorted(moving.values(), key=lambda j: int(model.jnt_dofadr[j]))


def _carriers(model: mujoco.MjModel, chain: list[int]) -> np.ndarray:
    """For each body, the chain body it moves with once locked joints are held (0: fixed to the world)."""
    moving = {int(model.jnt_bodyid[j]) for j in chain}
    out = np.zeros(model.nbody, dtype=int)
    for b in range(1, model.nbody):
        out[b] = b if b in moving else out[int(model.body_parentid[b])]
    return out


def _refuse(model: mujoco.MjModel, chain: list[int], carrier: np.ndarray) -> None:
    """One line for what the experiment cannot honour (module docstring)."""
    opt = model.opt
    if opt.density != 0 or opt.viscosity != 0 or np.any(opt.wind != 0):
        raise ValueError(
            f"the model has fluid forces (option density={opt.density:g}, viscosity={opt.viscosity:g}, "
            f"wind={opt.wind.tolist()}): the compensation does not model them; set them to 0"
        )
    for j in chain:
        if model.jnt_stiffness[j] != 0:
            raise ValueError(
                f"{_joint(model, j)} has stiffness {model.jnt_stiffness[j]:g} N m/rad: the experiment and its linear "
                "theory have no joint springs"
            )
    for b in range(1, model.nbody):
        if carrier[b] != 0 and model.body_gravcomp[b] != 0:
            raise ValueError(
                f"{_body(model, b)} has gravcomp={model.body_gravcomp[b]:g}: gravity compensation inside the model "
                "would hide the weight the experiment measures"
            )
    if model.nplugin:
        raise ValueError(f"the model uses {model.nplugin} engine plugin(s): their forces are not modelled")
    if model.nflex:
        raise ValueError(f"the model has {model.nflex} flex(es): only rigid serial arms are supported")


def _internal_tendons(model: mujoco.MjModel, locked: set[int], carrier: np.ndarray) -> set[int]:
    """Tendons inside a locked branch (removed with it); any other tendon is refused."""
    out = set()
    for t in range(model.ntendon):
        adr, num = int(model.tendon_adr[t]), int(model.tendon_num[t])
        joints, bodies = [], []
        for w in range(adr, adr + num):
            kind, obj = int(model.wrap_type[w]), int(model.wrap_objid[w])
            if kind == mujoco.mjtWrap.mjWRAP_JOINT:
                joints.append(obj)
            elif kind == mujoco.mjtWrap.mjWRAP_SITE:
                bodies.append(int(model.site_bodyid[obj]))
            elif kind in (mujoco.mjtWrap.mjWRAP_SPHERE, mujoco.mjtWrap.mjWRAP_CYLINDER):
                bodies.append(int(model.geom_bodyid[obj]))
        if all(j in locked for j in joints) and len({int(carrier[b]) for b in bodies}) <= 1:
            out.add(t)
        else:
            raise ValueError(
                f"{describe(model, _OBJ.mjOBJ_TENDON, t, 'tendon')} acts on the chain: tendons are not modelled by "
                "the compensation (only tendons inside a locked branch are allowed)"
            )
    return out


def _internal_equalities(model: mujoco.MjModel, locked: set[int], carrier: np.ndarray) -> set[int]:
    """Equality constraints inside a locked branch (removed with it); any other is refused."""
    out = set()
    eq = mujoco.mjtEq
    for e in range(model.neq):
        kind, a, b = int(model.eq_type[e]), int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
        inside = False
        world = ""
        if kind == eq.mjEQ_JOINT:
            inside = a in locked and (b < 0 or b in locked)
        elif kind in (eq.mjEQ_CONNECT, eq.mjEQ_WELD):
            if int(model.eq_objtype[e]) == _OBJ.mjOBJ_SITE:
                a, b = int(model.site_bodyid[a]), int(model.site_bodyid[b])
            inside = carrier[a] == carrier[b]
            if carrier[a] == 0 or carrier[b] == 0:
                world = f" ({'weld' if kind == eq.mjEQ_WELD else 'connect'} to the world)"
        if not inside:
            raise ValueError(
                f"{describe(model, _OBJ.mjOBJ_EQUALITY, e, 'equality constraint')}{world} constrains the chain: "
                "equality constraints are not modelled by the compensation (only those inside a locked branch are "
                "allowed)"
            )
        out.add(e)
    return out


def _check_fused(unfused: mujoco.MjModel, fused: mujoco.MjModel) -> None:
    """Fusing must not change the dynamics: qfrc_bias and the mass matrix at random states, to round-off."""
    rng = np.random.default_rng(0)
    du, df = mujoco.MjData(unfused), mujoco.MjData(fused)
    n = fused.nv
    if unfused.nv != n:
        raise ValueError(f"fusing changed the number of joints from {unfused.nv} to {n}")
    for _ in range(3):
        q, v = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
        for m, d in ((unfused, du), (fused, df)):
            d.qpos[:], d.qvel[:] = q, v
            mujoco.mj_forward(m, d)
        Mu, Mf = np.zeros((n, n)), np.zeros((n, n))
        mujoco.mj_fullM(unfused, du, Mu)
        mujoco.mj_fullM(fused, df, Mf)
        scale = np.max(np.abs(du.qfrc_bias)) + np.max(np.abs(Mu)) + 1e-300
        gap = max(np.max(np.abs(du.qfrc_bias - df.qfrc_bias)), np.max(np.abs(Mu - Mf)))
        if gap > 1e-9 * scale:
            raise ValueError(f"fusing the jointless bodies changed the dynamics by {gap:.3g} (of {scale:.3g})")
