"""Forward kinematics of DynBench's Panda in torch (pytorch-kinematics on the robot's own MJCF): the
TCP pose of any joint configuration, batched and differentiable. The runtime's roll-forward reads the
future TCP from it; the estimate head places the wrist camera with it."""

from __future__ import annotations

import numpy as np
import pytorch_kinematics as pk
import torch

from dsdyn.dynbench.robot import panda_xml


def _patch_joint_types() -> None:
    # pytorch-kinematics 0.10 keys its MuJoCo joint-type map by enum members; with mujoco 4 those no
    # longer hash like the numpy ints it looks up (KeyError(np.int32(3))). Plain int keys match both.
    table = pk.mjcf.JOINT_TYPE_MAP
    plain = {int(key): value for key, value in table.items()}
    table.clear()
    table.update(plain)


class PandaKinematics:
    """Batched forward kinematics of our Panda's TCP (float32 or float64, any torch device)."""

    def __init__(self, dtype: torch.dtype = torch.float32, device: str = "cpu"):
        _patch_joint_types()
        # Our Panda has no mesh files, so its MJCF string loads from any working directory.
        self.chain = pk.build_serial_chain_from_mjcf(panda_xml(), "tcp").to(dtype=dtype, device=device)
        self.dtype, self.device = dtype, device

    def tcp(self, q: np.ndarray | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP position (B, 3) and rotation matrix (B, 3, 3) for joint configurations (B, 7)."""
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device).reshape(-1, 7)
        m = self.chain.forward_kinematics(q).get_matrix()
        return m[:, :3, 3], m[:, :3, :3]
