"""OscId: identify a robot arm's dynamics parameters by minimising its natural oscillation.

Importing the package registers the environments `OscId-1dof`, `OscId-2dof`
and `OscId-3dof` (Jamisola & Dadios, 2009). The experiment runs without
gymnasium too: see `osc_env.experiment.Experiment`.
"""

import osc_env._gl  # noqa: F401  first: a headless OpenGL backend before anything imports mujoco

# isort: split
from gymnasium.envs.registration import register

from osc_env.dynamics import Lumped, factor_names, n_factors
from osc_env.experiment import Experiment, ExperimentConfig, ExperimentResult
from osc_env.robot import ChainParams, make_model

#: The package version, the one source of it (pyproject.toml reads it from here).
__version__ = "0.1.0"

__all__ = [
    "__version__",
    "ChainParams",
    "Experiment",
    "ExperimentConfig",
    "ExperimentResult",
    "Lumped",
    "ENV_IDS",
    "factor_names",
    "make_model",
    "n_factors",
]

#: Registered ids and their number of links.
ENV_IDS: dict[str, int] = {"OscId-1dof": 1, "OscId-2dof": 2, "OscId-3dof": 3}

for _env_id, _n in ENV_IDS.items():
    register(
        id=_env_id,
        entry_point="osc_env.env:OscIdEnv",
        vector_entry_point="osc_env.vector_env:make_vector",
        kwargs={"n_links": _n},
        disable_env_checker=False,
    )

#: Learn-to-search ids (an episode is a session of K experiments, see
#: `osc_env.search_env.OscIdSearchEnv`) and their number of links.
SEARCH_ENV_IDS: dict[str, int] = {"OscIdSearch-1dof": 1, "OscIdSearch-2dof": 2, "OscIdSearch-3dof": 3}

for _env_id, _n in SEARCH_ENV_IDS.items():
    register(id=_env_id, entry_point="osc_env.search_env:OscIdSearchEnv", kwargs={"n_links": _n})

#: The OscId envs with a float32 action in [-1, 1] mapped onto the factor box, for learners with
#: default settings (`osc_env.wrappers.UnitAction`), and their number of links.
UNIT_ENV_IDS: dict[str, int] = {"OscIdUnit-1dof": 1, "OscIdUnit-2dof": 2, "OscIdUnit-3dof": 3}

for _env_id, _n in UNIT_ENV_IDS.items():
    register(id=_env_id, entry_point="osc_env.wrappers:make_unit_env", kwargs={"n_links": _n})
