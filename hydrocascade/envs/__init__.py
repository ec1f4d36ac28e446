"""Gymnasium environments: one per bundled rig (docs/rl.md). Needs the ``rl`` extra
(``pip install 'hydrocascade[rl]'``).

Importing this module registers ``HydroCascade/<rig>-v0`` for every bundled rig
(``hydrocascade rigs``)::

    import gymnasium as gym
    import hydrocascade.envs  # noqa: F401  (registers the environments)

    env = gym.make("HydroCascade/paper-v0", overrides=["simulation.duration=6"])

or, without the import, ``gym.make("hydrocascade.envs:HydroCascade/paper-v0")``.
"""

from __future__ import annotations

try:
    import gymnasium as gym
except ModuleNotFoundError as e:  # pragma: no cover - depends on the installation
    raise ModuleNotFoundError(
        "hydrocascade.envs needs gymnasium: pip install 'hydrocascade[rl]'") from e

from ..rigs import bundled_rigs
from .expert import CascadeExpert
from .hydraulic_arm import (
    EFFORT_WEIGHT,
    ERROR_CAP,
    ERROR_SCALE,
    OBSERVATION_PARTS,
    HydraulicArmEnv,
    make_config,
    observation_bounds,
)

ENTRY_POINT = "hydrocascade.envs.hydraulic_arm:HydraulicArmEnv"
#: the Gymnasium namespace of the ids
NAMESPACE = "HydroCascade"


def env_id(rig: str) -> str:
    """The registered id of a bundled rig's environment."""
    return f"{NAMESPACE}/{rig}-v0"


def register_envs() -> list[str]:
    """Register an environment per bundled rig (again: no effect); returns their ids."""
    ids = []
    for rig in bundled_rigs():
        i = env_id(rig.name)
        if i not in gym.registry:
            gym.register(id=i, entry_point=ENTRY_POINT, kwargs={"rig": rig.name},
                         nondeterministic=False)
        ids.append(i)
    return ids


ENV_IDS = register_envs()

__all__ = ["HydraulicArmEnv", "CascadeExpert", "ENV_IDS", "NAMESPACE", "env_id", "register_envs",
           "make_config", "observation_bounds", "OBSERVATION_PARTS", "ERROR_SCALE",
           "EFFORT_WEIGHT", "ERROR_CAP"]
