"""OscId: identify a robot arm's dynamics parameters by minimising its natural oscillation.

Importing the package registers with Gymnasium, by "module:Class" entry points
(nothing heavy is imported), the planar chains `OscId-1dof`, `OscId-2dof` and
`OscId-3dof` (Jamisola & Dadios, 2009), the serial arms `OscId-arm` (`model=`
an MJCF path or text), `OscId-ur5e` and `OscId-iiwa14` (one experiment per
episode, both on `osc_env.envs.base.OscIdBaseEnv`, vectorised by
`gym.make_vec`; `one_experiment_ids()` lists them), the chains behind a
[-1, 1] action `OscIdUnit-1dof`, `-2dof`, `-3dof`, and the learn-to-search ids
`OscIdSearch-1dof`, `-2dof`, `-3dof`. When Gymnasium is not loaded yet, the ids
are registered the moment it is (a one-shot import hook), so `import osc_env`
loads neither Gymnasium nor MuJoCo, and `import osc_env; gym.make("OscId-3dof")`
works in either order. The package's names (`Experiment`, `ExperimentConfig`,
...) are imported on first access. The experiments run without Gymnasium:
see `osc_env.chain.experiment.Experiment` and `osc_env.arm.experiment.ArmExperiment`.

First of all it picks a headless OpenGL backend for MuJoCo when none is set
and there is no display (`osc_env.core.gl`: EGL, else OSMesa), so rendering works
in a plain shell.
"""

from __future__ import annotations

import osc_env.core.gl  # noqa: F401  first: a headless OpenGL backend before anything imports mujoco

# isort: split
import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from types import ModuleType
from typing import Any

#: The package version, the one source of it (pyproject.toml reads it from here).
__version__ = "0.1.0"

__all__ = [
    "__version__",
    "ARM_ENV_IDS",
    "ENV_IDS",
    "SEARCH_ENV_IDS",
    "UNIT_ENV_IDS",
    "ChainParams",
    "Experiment",
    "ExperimentConfig",
    "ExperimentResult",
    "FactorSpace",
    "Lumped",
    "factor_names",
    "make_model",
    "n_factors",
    "one_experiment_ids",
]

#: Registered ids and their number of links.
ENV_IDS: dict[str, int] = {"OscId-1dof": 1, "OscId-2dof": 2, "OscId-3dof": 3}

#: Learn-to-search ids (an episode is a session of K experiments, see
#: `osc_env.envs.search.OscIdSearchEnv`) and their number of links.
SEARCH_ENV_IDS: dict[str, int] = {"OscIdSearch-1dof": 1, "OscIdSearch-2dof": 2, "OscIdSearch-3dof": 3}

#: The OscId envs with a float32 action in [-1, 1] mapped onto the factor box, for learners with
#: default settings (`osc_env.envs.wrappers.UnitAction`), and their number of links.
UNIT_ENV_IDS: dict[str, int] = {"OscIdUnit-1dof": 1, "OscIdUnit-2dof": 2, "OscIdUnit-3dof": 3}
#: Serial-arm ids (`osc_env.envs.arm.OscIdArmEnv`) and their shipped parameters; `OscId-arm` takes `model=`.
ARM_ENV_IDS: dict[str, str] = {"OscId-ur5e": "ur5e", "OscId-iiwa14": "iiwa14"}

#: Public names, imported from their modules on first access.
_LAZY: dict[str, str] = {
    "ChainParams": "osc_env.chain.robot",
    "make_model": "osc_env.chain.robot",
    "Experiment": "osc_env.chain.experiment",
    "ExperimentConfig": "osc_env.plant.config",
    "ExperimentResult": "osc_env.plant.result",
    "FactorSpace": "osc_env.core.space",
    "Lumped": "osc_env.chain.dynamics",
    "factor_names": "osc_env.chain.dynamics",
    "n_factors": "osc_env.chain.dynamics",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'osc_env' has no attribute {name!r}")


def one_experiment_ids() -> list[str]:
    """The registered ids with one experiment per episode (the chains and the arms), from Gymnasium's registry."""
    from gymnasium.envs.registration import registry

    register_envs()
    plants = ("osc_env.envs.chain:", "osc_env.envs.arm:")
    return sorted(i for i, spec in registry.items() if str(spec.entry_point).startswith(plants))


def register_envs() -> None:
    """Register the OscId ids with Gymnasium (idempotent); imports Gymnasium's registry only."""
    from gymnasium.envs.registration import register, registry

    for env_id, n in ENV_IDS.items():
        if env_id not in registry:
            register(
                id=env_id,
                entry_point="osc_env.envs.chain:OscIdEnv",
                vector_entry_point="osc_env.envs.vector:make_vector",
                kwargs={"n_links": n},
                disable_env_checker=False,
            )
    for env_id, n in SEARCH_ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point="osc_env.envs.search:OscIdSearchEnv", kwargs={"n_links": n})
    for env_id, n in UNIT_ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point="osc_env.envs.wrappers:make_unit_env", kwargs={"n_links": n})
    for env_id, arm in {"OscId-arm": None, **ARM_ENV_IDS}.items():
        if env_id not in registry:
            register(
                id=env_id,
                entry_point="osc_env.envs.arm:OscIdArmEnv",
                vector_entry_point="osc_env.envs.vector:make_arm_vector",
                kwargs={} if arm is None else {"arm": arm},
                disable_env_checker=False,
            )


class _RegisteringLoader(importlib.abc.Loader):
    """Gymnasium's own loader, followed by `register_envs()`."""

    def __init__(self, inner: importlib.abc.Loader) -> None:
        self.inner = inner

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self.inner.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        self.inner.exec_module(module)
        register_envs()


class _OnGymnasiumImport(importlib.abc.MetaPathFinder):
    """A one-shot finder: when `gymnasium` is first imported, register the ids right after."""

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> importlib.machinery.ModuleSpec | None:
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec("gymnasium")
        if spec is None or spec.loader is None:
            return spec
        spec.loader = _RegisteringLoader(spec.loader)
        return spec


if "gymnasium" in sys.modules:
    register_envs()
elif not any(isinstance(f, _OnGymnasiumImport) for f in sys.meta_path):
    sys.meta_path.insert(0, _OnGymnasiumImport())
