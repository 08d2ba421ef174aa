"""DynBench: nine dynamic manipulation tasks with a Franka Panda in MuJoCo.

Importing this package registers every task of every version with gymnasium as
`dynbench/<Name>-<version>`, e.g. `gymnasium.make("dynbench/ConveyorPick-v1", image_size=64)`; v1 is
what every command runs, v0 (`conveyor_pick-v0` on the command line) is kept so its results reproduce.
"""

import gymnasium as gym

from dsdyn.dynbench.tasks import VERSIONS


def _register() -> None:
    for tasks in VERSIONS.values():
        for cls in tasks.values():
            if cls.gym_id not in gym.registry:
                gym.register(
                    id=cls.gym_id, entry_point="dsdyn.dynbench.env:DynBenchEnv", kwargs={"task": cls().id}
                )


_register()
