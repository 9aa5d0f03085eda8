"""Any serial arm as its authors ship it: an MJCF or URDF path or text, side branches locked, jointless bodies fused.

docs/method.md section 10. `load_mjcf` reads the model with MuJoCo's own
parser (`mujoco.MjSpec`, assets relative to the file; a symlink is followed
to the real file, whose folder its relative paths start from; text's
`<include>`s are read from `assets`) and turns it into the serial chain of
hinges the experiment needs, changing nothing of the chain's dynamics:

- `package://NAME/rest` asset paths (URDF meshes) are resolved in memory as
  ROS tools resolve them, in `package_dirs`, then `ROS_PACKAGE_PATH`, then
  the folders above the file (`resolve_packages`); nothing is written;
- geoms whose mesh MuJoCo cannot decode (a `.dae`) are left out with a
  warning naming them, where the body's inertia is given; where it would
  come from that mesh, the load is refused (`drop_undecodable`);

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
element, never dropped in silence: joints other than hinges, bodies with
several joints and side branches, all at once (the message gives the whole
`lock=[...]` to pass, unnamed joints by id), a `<mujocoinclude>` fragment
(load the file that includes it), an inertia MuJoCo refuses (the body and
its principal values), joint
stiffness (springs), tendons and equality constraints (a weld to the world
among them) except those inside a locked branch, which are rigid there and
removed with it, `gravcomp` on a moving body, fluid forces (`density`,
`viscosity`, `wind`), plugins and flexes, and more than `MAX_JOINTS` joints.
MuJoCo's own errors reach the user whole. Damping, friction, the timestep and
the integrator are set by the experiment's config; contacts are off
(`osc_env.arm.experiment`).
"""

from __future__ import annotations

import os
import re
import warnings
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


#: MuJoCo's refusals of a body's inertia, and the body they name.
_INERTIA_ERROR = r"(positive eigenvalues|mass and inertia of moving bodies).*Element name '([^']*)', id (\d+)"


def _compile(spec: mujoco.MjSpec, given_text: bool) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as exc:
        text = " ".join(str(exc).split())
        found = re.search(_INERTIA_ERROR, text)
        if found:
            name, index = found.group(2), int(found.group(3))
            body = spec.body(name) if name else spec.bodies[index]
            if body is not None and body.explicitinertial and principal_inertia(body).min() <= 0:
                raise ValueError(inertia_message(body)) from exc
        hint = ""
        if given_text and "file" in str(exc).lower():
            hint = (
                " (the model was given as text: pass the MJCF file's path so that its assets load relative to it, "
                "or assets=<the folder its relative paths start from>)"
            )
        raise ValueError(f"MuJoCo could not compile the model: {exc}{hint}") from exc


def read_spec(
    model: str | Path, assets: str | Path | None = None, package_dirs: Iterable[str | Path] | None = None
) -> tuple[mujoco.MjSpec, bool]:
    """The `MjSpec` of an MJCF or URDF path or text, and whether it was text (module docstring).

    `assets` is the folder text's relative paths (its assets and `<include>`s) start from; `package_dirs` the
    first folders `package://` URIs are looked up in (`resolve_packages`). A path is read where it really lies
    (a symlink is followed), so that relative paths start from the real file's folder. Geoms whose mesh MuJoCo
    cannot decode are left out with a warning naming them (`drop_undecodable`). Raises ValueError (one line)
    for what is neither, a `<mujocoinclude>` fragment, an include or a `package://` URI that is not found, and
    MuJoCo's parse errors.
    """
    dirs = _package_dirs(package_dirs)
    text = str(model)
    given_text = text.lstrip().startswith("<")
    folder: Path | None = None
    try:
        if given_text:
            if assets is not None:
                folder = Path(assets)
                if not folder.is_dir():
                    raise ValueError(
                        f"assets must be a folder (where the model's relative paths start), got {assets!r}"
                    )
                folder = folder.resolve()
            _refuse_fragment(text, "the text", folder)
            spec = mujoco.MjSpec.from_string(text, include=_includes(text, folder))
            if folder is not None:
                spec.modelfiledir = str(folder) + "/"
        else:
            if not Path(text).is_file():
                raise ValueError(f"model must be an MJCF file path or MJCF text (or URDF), got {text[:80]!r}")
            if assets is not None:
                raise ValueError("assets applies to MJCF text; a file's assets load relative to the file")
            path = Path(text).resolve()  # a symlink's target: its relative paths start from its own folder
            folder = path.parent
            _refuse_fragment(path.read_text(errors="replace"), f"{text!r}", folder, path)
            spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
        if str(exc).startswith(_OURS):
            raise
        hint = ""
        if given_text and assets is None and "file" in str(exc).lower():
            hint = " (the model was given as text: pass assets=<the folder its relative paths and includes start from>)"
        raise ValueError(f"MuJoCo could not read the model: {exc}{hint}") from exc
    resolve_packages(spec, dirs, folder)
    drop_undecodable(spec)
    return spec, given_text


#: How the loader's own messages start (MuJoCo's are prefixed "MuJoCo could not read the model").
_OURS = ("model must be", "assets", "the text is", "the file", "include file")


def _package_dirs(package_dirs: Iterable[str | Path] | None) -> list[Path]:
    if package_dirs is None:
        return []
    if isinstance(package_dirs, (str, Path)):
        package_dirs = [package_dirs]
    out = []
    for d in package_dirs:
        if not isinstance(d, (str, Path)) or not Path(d).is_dir():
            raise ValueError(
                f"package_dirs must be folders (each a ROS package named like the package:// URI, or one that "
                f"holds it), got {d!r}"
            )
        out.append(Path(d).resolve())
    return out


def _refuse_fragment(text: str, what: str, folder: Path | None, path: Path | None = None) -> None:
    """A `<mujocoinclude>` file is a fragment of a model: one line saying to load the file that includes it."""
    head = re.sub(r"<\?.*?\?>|<!--.*?-->", "", text[:4096], flags=re.S).lstrip()
    if not head.startswith("<mujocoinclude"):
        return
    hint = ""
    if path is not None and folder is not None:
        pattern = rf"<include[^>]*file=[\"'][^\"']*{re.escape(path.name)}[\"']"
        users = sorted(
            os.path.relpath(p, folder)
            for d in (folder, folder.parent)
            for p in d.glob("*.xml")
            if p != path and re.search(pattern, _read(p))
        )
        hint = f" ({', '.join(users)} includes it)" if len(users) == 1 else f" ({', '.join(users)} include it)"
        hint = hint if users else ""
    raise ValueError(
        f"{'the text is' if path is None else 'the file ' + what + ' is'} a <mujocoinclude> fragment, meant to be "
        f"included by a model: load the MJCF file that includes it{hint}"
    )


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")[:1_000_000]
    except OSError:
        return ""


def _includes(text: str, folder: Path | None) -> dict[str, bytes] | None:
    """The files text's `<include>`s name (nested ones too), read from `folder`: MuJoCo would look for them in the
    current directory. None without a folder (MuJoCo's own error names a missing include)."""
    if folder is None:
        return None
    out: dict[str, bytes] = {}
    todo = [text]
    while todo:
        for name in re.findall(r"<include\s[^>]*?file\s*=\s*[\"']([^\"']+)[\"']", todo.pop()):
            if name in out:
                continue
            where = Path(name) if Path(name).is_absolute() else folder / name
            if not where.is_file():
                raise ValueError(f"include file {name!r} is not in assets={str(folder)!r}: give the folder it is in")
            out[name] = where.read_bytes()
            todo.append(out[name].decode(errors="replace"))
    return out


def resolve_packages(spec: mujoco.MjSpec, package_dirs: list[Path], folder: Path | None) -> None:
    """Every `package://NAME/rest` asset file of `spec` (meshes, textures, height fields, skins) as the path of the
    file, the way ROS tools find it: `NAME/rest` or `rest` in a folder of `package_dirs` (one that holds the
    package, or is it), then in the `ROS_PACKAGE_PATH` environment variable's folders, then in the folders
    above `folder` (a folder named NAME among them or beside them). Unresolved: a ValueError naming the URI and
    the three places tried. A `file://` URI is its path."""
    env = os.environ.get("ROS_PACKAGE_PATH", "")
    ros = [Path(p) for p in env.split(os.pathsep) if p]
    above = [] if folder is None else [folder, *folder.parents]
    for element in [*spec.meshes, *spec.textures, *spec.hfields, *spec.skins]:
        uri = str(element.file)
        if uri.startswith("file://"):  # a URDF's file:// URI is a plain path
            element.file = uri[len("file://") :]
            continue
        if not uri.startswith("package://"):
            continue
        name, _, rest = uri[len("package://") :].lstrip("/").partition("/")
        for base in package_dirs + ros + above:
            found = next((c for c in (base / name / rest, base / rest) if c.is_file() and _named(c, rest, name)), None)
            if found is not None:
                element.file = str(found)
                break
        else:
            raise ValueError(
                f"package://{name}/{rest} not found: not in package_dirs "
                f"{[str(d) for d in package_dirs] if package_dirs else '(none given)'}, not in ROS_PACKAGE_PATH "
                f"({repr(env) if env else 'unset'}), and no folder named {name!r} above "
                f"{str(folder) if folder is not None else 'the text (no file, no assets)'}; "
                f"pass package_dirs=[the folder that holds {name}]"
            )


def _named(candidate: Path, rest: str, name: str) -> bool:
    """Whether `candidate` (.../rest) lies in a folder named `name`: the package itself."""
    parts = Path(rest).parts
    root = candidate.parents[len(parts) - 1] if parts else candidate
    return root.name == name


def _can_decode(ext: str) -> bool:
    """Whether MuJoCo has a decoder for mesh files ending in `ext` (asked of MuJoCo itself, once per ending)."""
    ext = ext.lower()
    if ext not in _DECODERS:
        xml = (
            f'<mujoco><asset><mesh name="m" file="probe{ext}"/></asset><worldbody><body><inertial pos="0 0 0" '
            'mass="1" diaginertia="1 1 1"/><joint/><geom type="mesh" mesh="m"/></body></worldbody></mujoco>'
        )
        try:
            mujoco.MjModel.from_xml_string(xml, {f"probe{ext}": b"probe"})
            _DECODERS[ext] = True
        except ValueError as exc:
            _DECODERS[ext] = "no decoder" not in str(exc)
    return _DECODERS[ext]


_DECODERS: dict[str, bool] = {}


def drop_undecodable(spec: mujoco.MjSpec) -> None:
    """Leave out the geoms whose mesh file MuJoCo cannot decode (a `.dae`), with a warning naming them: contact is
    off and a body's `<inertial>` gives its dynamics. A ValueError naming the body when its inertia would come
    from that geometry (no `<inertial>`, or `inertiafromgeom="true"`)."""
    bad = {str(m.name): m for m in spec.meshes if m.file and not _can_decode(Path(str(m.file)).suffix)}
    if not bad:
        return
    from_geom = spec.compiler.inertiafromgeom == mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE
    dropped = []
    for geom in list(spec.geoms):
        if geom.type != mujoco.mjtGeom.mjGEOM_MESH or str(geom.meshname) not in bad:
            continue
        body = geom.parent
        if from_geom or not body.explicitinertial:
            raise ValueError(
                f"body {body.name!r} takes its inertia from mesh {bad[str(geom.meshname)].file!r}, which MuJoCo "
                "cannot decode: give the link an <inertial> (mass, origin, inertia), or the mesh as .stl or .obj"
            )
        file = Path(str(bad[str(geom.meshname)].file)).name
        dropped.append(f"{geom.name or 'a geom'} of body {body.name!r} ({file})")
        spec.delete(geom)
    for mesh in bad.values():
        spec.delete(mesh)
    warnings.warn(
        f"left out {len(dropped)} geom(s) whose mesh MuJoCo cannot decode (contact is off and their bodies' "
        f"<inertial> gives the dynamics): {', '.join(dropped)}",
        UserWarning,
        stacklevel=3,
    )


def principal_inertia(body: mujoco.MjsBody) -> np.ndarray:
    """A spec body's principal moments of inertia (kg m^2), ascending, from its full or diagonal inertia."""
    full = np.asarray(body.fullinertia, dtype=float)
    if np.isfinite(full[0]):
        xx, yy, zz, xy, xz, yz = full
        return np.asarray(np.linalg.eigvalsh(np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])))
    return np.sort(np.asarray(body.inertia, dtype=float))


def inertia_message(body: mujoco.MjsBody) -> str:
    """One line naming a body whose inertia is not positive definite, its principal values and what to do."""
    values = ", ".join(f"{v:.6g}" for v in principal_inertia(body))
    if body.mass <= mujoco.mjMINVAL:
        return (
            f"body {body.name!r} moves but has mass {body.mass:.6g} kg and principal inertia {values} kg m^2: a "
            "moving body needs both above 0; give it a mass and positive principal moments in the file"
        )
    return (
        f"body {body.name!r} has an inertia that is not positive definite: principal values {values} kg m^2 "
        f"(mass {body.mass:.6g} kg); give it principal moments above 0 in the file"
    )


def load_mjcf(
    model: str | Path | mujoco.MjModel,
    *,
    lock: Iterable[str | int] | None = (),
    assets: str | Path | None = None,
    package_dirs: Iterable[str | Path] | None = None,
) -> mujoco.MjModel:
    """The serial hinge chain of an MJCF or URDF path or text (module docstring), or a model as is.

    Args:
        model: an MJCF or URDF file path, its text, or a compiled `MjModel`
            (returned unchanged: it cannot be fused or locked,
            `check_serial_hinge_chain` judges it).
        lock: joints to hold at their reference (side branches): names, or
            ids (ints) for unnamed joints; None locks none.
        assets: for text, the folder its relative asset paths and includes
            start from.
        package_dirs: folders to look for `package://NAME/...` files in
            first, each the package NAME itself or a folder holding it
            (then `ROS_PACKAGE_PATH`, then the folders above the file).

    Returns:
        The fused, compiled serial chain.

    Raises:
        ValueError: one line naming what cannot be read or honoured (module
            docstring).
    """
    try:
        locks: list[str | int] = [] if lock is None else [lock] if isinstance(lock, str) else list(lock)
    except TypeError:
        raise ValueError(f"lock must be a joint name or a list of joint names (or None: none), got {lock!r}") from None
    if isinstance(model, mujoco.MjModel):
        if locks or assets is not None or package_dirs is not None:
            raise ValueError("lock, assets and package_dirs need the model's path or text, not a compiled MjModel")
        return model
    spec, given_text = read_spec(model, assets, package_dirs)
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


def _lock_ids(model: mujoco.MjModel, names: list[str | int]) -> set[int]:
    """The joint ids `lock` names: joint names, or joint ids (ints) for unnamed joints."""
    ids = set()
    for name in names:
        if isinstance(name, (int, np.integer)) and not isinstance(name, bool):
            if not 0 <= int(name) < model.njnt or mujoco.mj_id2name(model, _OBJ.mjOBJ_JOINT, int(name)):
                raise ValueError(
                    f"lock takes a joint id only for an unnamed joint (0 <= id < {model.njnt}), got {name!r}: "
                    "name a named joint by its name"
                )
            ids.add(int(name))
            continue
        if not isinstance(name, str):
            raise ValueError(f"lock must name joints (strings, or ids of unnamed joints), got {name!r}")
        j = mujoco.mj_name2id(model, _OBJ.mjOBJ_JOINT, name)
        if j < 0:
            raise ValueError(f"lock names joint {name!r}, which the model does not have")
        ids.add(int(j))
    return ids


def _name(model: mujoco.MjModel, j: int) -> str:
    return mujoco.mj_id2name(model, _OBJ.mjOBJ_JOINT, j) or f"joint {j} (unnamed)"


def _serial_chain(model: mujoco.MjModel, locked: set[int]) -> list[int]:
    """The unlocked joints, base outward, checked to be one hinge per body on a path from the world.

    Anything else is one ValueError naming every joint off the chain at once, with the whole `lock=[...]` to
    pass: joints other than hinges, bodies with several joints, and the side branches. Where moving branches
    meet, the chain follows the branch with the most hinges; branches that tie below a moving body (a hand's
    fingers) are all side, branches that tie below the world (two arms) keep the first.
    """
    free = [j for j in range(model.njnt) if j not in locked]
    if not free:
        raise ValueError("the model has no joints (or all are locked): need a serial chain of hinge joints")
    kinds = {0: "free", 1: "ball", 2: "slide"}
    per_body: dict[int, list[int]] = {}
    for j in free:
        per_body.setdefault(int(model.jnt_bodyid[j]), []).append(j)
    issues, off = [], []
    moving: dict[int, int] = {}  # body -> its hinge, for bodies with exactly one free joint, a hinge
    not_hinge: dict[str, list[int]] = {}
    for b, js in per_body.items():
        bad = [j for j in js if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE]
        for j in bad:
            not_hinge.setdefault(kinds[int(model.jnt_type[j])], []).append(j)
        if not bad and len(js) > 1:
            issues.append(f"{_body(model, b)} carries several joints (one hinge per body is supported)")
        if bad or len(js) > 1:
            off += js
        else:
            moving[b] = js[0]
    for kind, js in not_hinge.items():
        if len(js) == 1:
            issues.append(f"{_joint(model, js[0])} is a {kind} joint, not a hinge")
        else:
            issues.append(f"joints {[_name(model, j) for j in js]} are {kind} joints, not hinges")
    children: dict[int, list[int]] = {}  # nearest moving ancestor (0: the world) -> moving bodies below it
    for b in sorted(moving):
        a = int(model.body_parentid[b])
        while a != 0 and a not in moving:
            a = int(model.body_parentid[a])
        children.setdefault(a, []).append(b)
    depth: dict[int, int] = {}
    for b in sorted(moving, reverse=True):  # children have larger ids than their parents
        depth[b] = 1 + max((depth[c] for c in children.get(b, [])), default=0)
    chain: list[int] = []
    at = 0
    while children.get(at):
        kids = children[at]
        best = max(depth[k] for k in kids)
        tops = [k for k in kids if depth[k] == best]
        if len(kids) > 1:
            where = "the world" if at == 0 else _body(model, at)
            branches = [[_name(model, j) for j in _below(k, children, moving)] for k in kids]
            issues.append(f"the arm branches below {where} into {branches}")
        if at != 0 and len(tops) > 1:
            break
        at = tops[0]
        chain.append(moving[at])
    off += [j for j in moving.values() if j not in chain]
    if off:
        if not chain:
            raise ValueError(f"the model has no serial chain of hinge joints: {'; '.join(issues)}")
        # Unnamed joints by their id (what `lock` takes for them).
        names = [mujoco.mj_id2name(model, _OBJ.mjOBJ_JOINT, j) or j for j in sorted(locked | set(off))]
        raise ValueError(
            f"the model is not one serial chain of hinges: {'; '.join(issues)}; hold every joint off the arm's "
            f"chain at its reference with lock={names} (the chain is then {[_name(model, j) for j in chain]})"
        )
    if len(chain) > MAX_JOINTS:
        raise ValueError(f"the arm has {len(chain)} joints; at most {MAX_JOINTS} are supported (see MAX_JOINTS)")
    return sorted(chain, key=lambda j: int(model.jnt_dofadr[j]))


def _below(root: int, children: dict[int, list[int]], moving: dict[int, int]) -> list[int]:
    """The hinges of the moving bodies at and below `root`, depth first."""
    out = [moving[root]]
    for c in children.get(root, []):
        out += _below(c, children, moving)
    return out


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
