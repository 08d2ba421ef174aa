"""DynBenchEnv: one task, one robot, two cameras, as a gymnasium environment.

Observation (a dict): `front`, `wrist` (H, W, 3) uint8 RGB; `qpos` measured joints (7, rad);
`qtarget` commanded joint targets (7, rad); `gripper` measured opening (fraction); `gripper_cmd`
last gripper command; `ee_pos` (3, m) and `ee_quat` (4, wxyz) of the TCP; `instruction` (str);
`privileged` object state (see `Task.object_state`), for experts and checks only; with
`target_masks`, `target_mask` {camera: (H, W) bool}, the moving target's visible pixels (for
`eval --perturb target-occlusion`).
Actions and their bounds are described in `dsdyn.dynbench.spec`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from dsdyn.dynbench import spec as S
from dsdyn.dynbench.base import Expert, Task, scale_speeds
from dsdyn.dynbench.render import full_quality, make_renderer
from dsdyn.dynbench.sim import Sim, build_model, robot_model
from dsdyn.errors import DsdynError

CAMERAS = ("front", "wrist")
RENDER_GROUPS = (0, 1, 2)
"""Geom groups drawn by the fast render profile (4 holds sites)."""
VISUAL_MESH_GROUP = 5
"""The Menagerie Panda's detailed visual meshes, drawn only with quality='full' (100x slower on a CPU)."""


class NonFiniteAction(DsdynError, ValueError):
    """An action with NaN or infinite entries."""


class DynBenchEnv(gym.Env):
    """A DynBench task as a gymnasium environment (30 Hz control)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": S.CONTROL_HZ}

    def __init__(
        self,
        task: Task | str,
        robot: str = "panda",
        image_size: int = 64,
        cameras: tuple[str, ...] = CAMERAS,
        render_mode: str | None = None,
        quality: str = "fast",
        speed_scale: float = 1.0,
        time_limit: int | None = None,
        target_masks: bool = False,
    ):
        from dsdyn.dynbench.tasks import make_task

        self.task = make_task(task) if isinstance(task, str) else task
        if time_limit is not None and time_limit < 1:
            raise DsdynError(f"an episode needs a time limit of at least one step, not {time_limit}")
        self._time_limit = time_limit
        self.target_masks = target_masks
        self.robot = robot_model(robot)
        self.image_size = image_size
        self.cameras = tuple(cameras)
        self.render_mode = render_mode
        self.model = build_model(self.task.objects_xml(), self.task.actuators_xml(), self.robot)
        self.sim = Sim(self.model, self.robot)
        if quality not in ("fast", "full"):
            raise DsdynError(f"render quality must be 'fast' or 'full', not {quality!r}")
        self.quality = quality
        if not 0.0 < speed_scale <= 5.0:
            raise DsdynError(f"speed scale must be in (0, 5], not {speed_scale}")
        self.speed_scale = float(speed_scale)
        """Every object speed of the task times this (the difficulty axis; 1: the benchmark's)."""
        if quality == "full":
            full_quality(self.model)
        self._renderer: mujoco.Renderer | None = None
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[:] = 0
        self._scene_option.sitegroup[:] = 0
        for g in RENDER_GROUPS + ((VISUAL_MESH_GROUP,) if quality == "full" else ()):
            self._scene_option.geomgroup[g] = 1

        n_priv = 10 * len(self.task.tracked)

        def box(n: int, lo, hi) -> gym.spaces.Box:
            return gym.spaces.Box(
                np.broadcast_to(lo, (n,)).astype(np.float32),
                np.broadcast_to(hi, (n,)).astype(np.float32),
                dtype=np.float32,
            )

        spaces: dict[str, gym.Space] = {
            cam: gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8) for cam in self.cameras
        }
        # Positions in metres stay within a 5 m box; privileged velocities within 50 m/s.
        spaces.update(
            qpos=box(7, S.JOINT_LOWER - 0.1, S.JOINT_UPPER + 0.1),
            qtarget=box(7, S.JOINT_LOWER, S.JOINT_UPPER),
            gripper=box(1, -0.1, 1.1),
            gripper_cmd=box(1, 0.0, 1.0),
            ee_pos=box(3, -5.0, 5.0),
            ee_quat=box(4, -1.0, 1.0),
            privileged=box(n_priv, -50.0, 50.0),
            context=box(self.task.context_dim, -1.0, 1.0),
            instruction=gym.spaces.Text(max_length=256, charset=_CHARSET),
        )
        if target_masks:
            mask = gym.spaces.MultiBinary((image_size, image_size))
            spaces["target_mask"] = gym.spaces.Dict({cam: mask for cam in self.cameras})
            self._target_geoms = body_geoms(self.model, self.task.moving)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(S.ACTION_LOW, S.ACTION_HIGH, dtype=np.float32)
        self.params: dict[str, Any] = {}
        self.instruction = ""
        self.qtarget = self.task.start_qpos.copy()
        self.gripper_cmd = self.task.start_gripper
        self.steps = 0
        self._held = 0

    # --- gymnasium API ---------------------------------------------------------------------
    @property
    def time_limit(self) -> int:
        """Steps after which an episode is truncated (the task's unless told otherwise)."""
        return self.task.time_limit if self._time_limit is None else int(self._time_limit)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random  # seeded by `seed`; a reset without a seed continues its stream
        self.params = self.task.sample(rng)
        if self.speed_scale != 1.0:
            self.params = scale_speeds(self.params, self.speed_scale)
        self.instruction = self.task.instructions[int(rng.integers(len(self.task.instructions)))]
        mujoco.mj_resetData(self.model, self.sim.data)
        self.qtarget = self.task.start_qpos.copy()
        self.gripper_cmd = float(self.task.start_gripper)
        self.sim.set_arm(self.qtarget, self.gripper_cmd)
        self.task.reset(self.sim, self.params)
        mujoco.mj_forward(self.model, self.sim.data)
        self.steps, self._held = 0, 0
        return self._observe(), self._info(False)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (S.ACTION_DIM,):
            raise ValueError(f"action must have shape ({S.ACTION_DIM},), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise NonFiniteAction(f"action has non-finite entries at step {self.steps}: {action.tolist()}")
        action = S.clip_action(action)
        self.qtarget = np.clip(self.qtarget + action[:7], S.JOINT_LOWER, S.JOINT_UPPER)
        self.gripper_cmd = S.binarize_gripper(action[7])
        self.sim.command(self.qtarget, self.gripper_cmd)
        self.task.before_step(self.sim, self.params)
        self.sim.step()
        self.steps += 1
        success = self.task.success(self.sim, self.params)
        self._held = self._held + 1 if success else 0
        terminated = self._held >= self.task.success_hold
        truncated = self.steps >= self.time_limit and not terminated
        return self._observe(), float(success), terminated, truncated, self._info(success)

    def render(self):
        return self.render_camera("front")

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- DynBench extras -------------------------------------------------------------------
    def expert(self) -> Expert:
        """The task's scripted expert for the current episode (call after reset)."""
        return self.task.expert(self.sim, self.params)

    def expert_action(self, expert: Expert) -> np.ndarray:
        return S.clip_action(expert.act(self.qtarget)).astype(np.float32)

    def episode_meta(self, seed: int) -> dict[str, Any]:
        """What an episode recording says about the current episode (call after reset)."""
        return {
            "task": self.task.name,
            "dynbench": self.task.version,
            "seed": seed,
            "instruction": self.instruction,
            "params": self.params,
            "cameras": list(self.cameras),
            "image_size": self.image_size,
            "robot": self.robot.name,
            "control_hz": S.CONTROL_HZ,
            "time_limit": self.time_limit,
            "speed_scale": self.speed_scale,
        }

    def render_camera(self, camera: str) -> np.ndarray:
        self._view(camera)
        return self._renderer.render()

    def body_masks(self, camera: str, bodies: Sequence[str]) -> np.ndarray:
        """(len(bodies), H, W) bool: the pixels of each body (and of the bodies below it) that `camera`
        sees now, what stands in front of it not counted: which tracked bodies a camera shows (one
        segmentation pass for them all; experiments/occlusion_oracle.py)."""
        self._view(camera)
        ids = self._segmentation()
        return np.stack([_geoms_in(ids, body_geoms(self.model, body)) for body in bodies])

    def _view(self, camera: str) -> None:
        """Point the renderer (made on first use) at the scene as `camera` sees it now."""
        if self._renderer is None:
            self._renderer = make_renderer(
                self.model, self.image_size, self.image_size, fast=self.quality == "fast"
            )
        self._renderer.update_scene(self.sim.data, camera=camera, scene_option=self._scene_option)

    def _segmentation(self) -> np.ndarray:
        """(H, W, 2) MuJoCo's segmentation (object id, type) of the view `_view` set last."""
        self._renderer.enable_segmentation_rendering()
        try:
            return self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()

    def _target_mask(self) -> np.ndarray:
        """(H, W) bool: the moving target's pixels in the view `render_camera` rendered last."""
        return _geoms_in(self._segmentation(), self._target_geoms)

    def _observe(self) -> dict[str, Any]:
        sim = self.sim
        obs: dict[str, Any] = {}
        masks = {}
        for cam in self.cameras:
            obs[cam] = self.render_camera(cam)
            if self.target_masks:
                masks[cam] = self._target_mask()
        if self.target_masks:
            obs["target_mask"] = masks
        obs.update(
            qpos=sim.qpos.astype(np.float32),
            qtarget=self.qtarget.astype(np.float32),
            gripper=np.array([sim.gripper_opening], np.float32),
            gripper_cmd=np.array([self.gripper_cmd], np.float32),
            ee_pos=sim.tcp_pos.astype(np.float32),
            ee_quat=sim.tcp_quat.astype(np.float32),
            instruction=self.instruction,
            privileged=self.task.object_state(sim),
            context=self.task.context(self.params),
        )
        return obs

    def _info(self, success: bool) -> dict[str, Any]:
        terms = self.task.diagnostics(self.sim, self.params)
        return {"success": bool(success), "steps": self.steps, **terms}


def _geoms_in(ids: np.ndarray, geoms: np.ndarray) -> np.ndarray:
    """(H, W) bool: where a segmentation `ids` (H, W, 2) shows one of `geoms`."""
    kinds = ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)  # an int: the enum is compared pixel by pixel
    return kinds & np.isin(ids[..., 0], geoms)


def body_geoms(model: mujoco.MjModel, body: str) -> np.ndarray:
    """The geom ids of a body and of every body below it."""
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if root < 0:
        raise DsdynError(f"the model has no body {body!r}")
    below = {root}
    for b in range(root + 1, model.nbody):  # a child's id is above its parent's
        if model.body_parentid[b] in below:
            below.add(b)
    return np.flatnonzero(np.isin(model.geom_bodyid, list(below)))


_CHARSET = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 ,.'-"
