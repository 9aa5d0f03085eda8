"""OscId: identify a robot arm's dynamics parameters by minimising its natural oscillation.

Importing the package registers the environments `OscId-1dof`, `OscId-2dof`
and `OscId-3dof` (Jamisola & Dadios, 2009), and for any serial arm of hinge
joints `OscId-arm` (`model=` an MJCF path or text) with the shipped
`OscId-ur5e` and `OscId-iiwa14`. The experiments run without gymnasium too:
see `osc_env.experiment.Experiment` and `osc_env.arm_experiment.ArmExperiment`.
"""

from gymnasium.envs.registration import register

from osc_env.dynamics import Lumped, factor_names, n_factors
from osc_env.experiment import Experiment, ExperimentConfig, ExperimentResult
from osc_env.robot import ChainParams, make_model

__all__ = [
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

#: Serial-arm ids (`osc_env.arm_env.OscIdArmEnv`) and their shipped parameters.
ARM_ENV_IDS: dict[str, str] = {"OscId-ur5e": "ur5e", "OscId-iiwa14": "iiwa14"}

register(id="OscId-arm", entry_point="osc_env.arm_env:OscIdArmEnv", disable_env_checker=False)
for _env_id, _arm in ARM_ENV_IDS.items():
    register(id=_env_id, entry_point="osc_env.arm_env:OscIdArmEnv", kwargs={"arm": _arm}, disable_env_checker=False)
