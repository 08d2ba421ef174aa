"""DynBench: nine dynamic manipulation tasks with a Franka Panda in MuJoCo.

Importing this package registers every task with gymnasium as `dynbench/<Name>-v0`, e.g.
`gymnasium.make("dynbench/ConveyorPick-v0", image_size=64)`.
"""

import gymnasium as gym

from dsdyn.dynbench.tasks import TASKS


def _register() -> None:
    for name, cls in TASKS.items():
        if cls.gym_id not in gym.registry:
            gym.register(id=cls.gym_id, entry_point="dsdyn.dynbench.env:DynBenchEnv", kwargs={"task": name})


_register()
