"""A DynBench scene compiled and running: model, data and the lookups tasks and experts share."""

from __future__ import annotations

import warnings
from functools import cached_property

import mujoco
import numpy as np

from dsdyn.dynbench import scene
from dsdyn.dynbench import spec as S
from dsdyn.dynbench.robot import ROBOTS, RobotModel


def build_model(objects_xml: str, actuators_xml: str, robot: RobotModel) -> mujoco.MjModel:
    """Compile a task's objects around the chosen robot into one model."""
    world = mujoco.MjSpec.from_string(
        scene.world_xml(objects_xml, actuators_xml).replace("{dt}", repr(S.PHYSICS_DT))
    )
    frame = world.worldbody.add_frame()
    # An empty prefix keeps the robot's names as they are. MuJoCo warns that such a model may not
    # save back to XML; we never save it, so that one warning is silenced (both its C and Python forms).
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda message: None)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Attaching a spec with an empty prefix")
            world.attach(robot.build(), frame=frame, prefix="")
            return world.compile()
    finally:
        mujoco.set_mju_user_warning(previous)


class Sim:
    """Model and data of one scene, with named access to bodies, joints and contacts."""

    def __init__(self, model: mujoco.MjModel, robot: RobotModel):
        self.model = model
        self.data = mujoco.MjData(model)
        self.robot = robot
        self.arm_qpos_adr = np.array([model.jnt_qposadr[model.joint(f"joint{i}").id] for i in range(1, 8)])
        self.arm_dof_adr = np.array([model.jnt_dofadr[model.joint(f"joint{i}").id] for i in range(1, 8)])
        self.arm_act = np.array([model.actuator(f"actuator{i}").id for i in range(1, 8)])
        self.gripper_act = model.actuator("gripper").id
        self.finger_qpos_adr = np.array(
            [model.jnt_qposadr[j.id] for j in (model.joint("finger_left"), model.joint("finger_right"))]
            if _has_joint(model, "finger_left")
            else [model.jnt_qposadr[model.joint(n).id] for n in ("finger_joint1", "finger_joint2")]
        )
        self.tcp_site = model.site("tcp").id
        self.pad_geoms = (model.geom("left_pad").id, model.geom("right_pad").id)
        self._geoms: dict[str, frozenset[int]] = {}
        self._movers: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    # --- robot -------------------------------------------------------------------------------
    @property
    def qpos(self) -> np.ndarray:
        """Measured arm joint positions (rad)."""
        return self.data.qpos[self.arm_qpos_adr].copy()

    @property
    def gripper_opening(self) -> float:
        """Measured gripper opening as a fraction of its travel (0 closed, 1 open)."""
        return float(np.mean(self.data.qpos[self.finger_qpos_adr]) / S.FINGER_MAX_OPENING)

    @property
    def tcp_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.tcp_site].copy()

    @property
    def tcp_quat(self) -> np.ndarray:
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self.tcp_site])
        return quat

    def set_arm(self, qpos: np.ndarray, gripper: float) -> None:
        """Place the arm and gripper (opening fraction) at rest, with matching servo targets."""
        self.data.qpos[self.arm_qpos_adr] = qpos
        self.data.qvel[self.arm_dof_adr] = 0.0
        self.data.qpos[self.finger_qpos_adr] = gripper * S.FINGER_MAX_OPENING
        self.command(qpos, gripper)

    def command(self, qtarget: np.ndarray, gripper: float) -> None:
        """Send joint targets (rad) and a gripper command in [0, 1] to the servos."""
        self.data.ctrl[self.arm_act] = qtarget
        self.data.ctrl[self.gripper_act] = gripper * self.robot.gripper_ctrl_scale

    # --- objects -----------------------------------------------------------------------------
    @cached_property
    def _body_ids(self) -> dict[str, int]:
        return {self.model.body(i).name: i for i in range(self.model.nbody)}

    def body_id(self, name: str) -> int:
        return self._body_ids[name]

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self.body_id(name)].copy()

    def body_quat(self, name: str) -> np.ndarray:
        return self.data.xquat[self.body_id(name)].copy()

    def body_vel(self, name: str) -> np.ndarray:
        """Linear velocity of a body's origin in the world frame (m/s)."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self.body_id(name), vel, 0)
        return vel[3:]

    def set_free(self, name: str, pos, quat=(1, 0, 0, 0), linvel=(0, 0, 0), angvel=(0, 0, 0)) -> None:
        """Place a free body and set its velocity (angular velocity in the world frame)."""
        joint = self.model.joint(f"{name}_free")
        qa, da = joint.qposadr[0], joint.dofadr[0]
        self.data.qpos[qa : qa + 3] = pos
        self.data.qpos[qa + 3 : qa + 7] = quat
        self.data.qvel[da : da + 3] = linvel
        # A free joint's angular velocity is expressed in the body frame.
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, np.asarray(quat, dtype=float))
        self.data.qvel[da + 3 : da + 6] = rot.reshape(3, 3).T @ np.asarray(angvel, dtype=float)

    def mover_ids(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(qpos addresses, dof addresses, actuator ids) of a mover's x and y slides (looked up once:
        v1's movers are driven every control step)."""
        if name not in self._movers:
            joints = [self.model.joint(f"{name}_{ax}") for ax in "xy"]
            self._movers[name] = (
                np.array([j.qposadr[0] for j in joints]),
                np.array([j.dofadr[0] for j in joints]),
                np.array([self.model.actuator(f"{name}_{ax}").id for ax in "xy"]),
            )
        return self._movers[name]

    def set_mover(self, name: str, xy, velocity) -> None:
        """Place a mover at `xy` and drive it at a constant planar `velocity` (m/s)."""
        qpos, dof, act = self.mover_ids(name)
        self.data.qpos[qpos] = xy
        self.data.qvel[dof] = velocity
        self.data.ctrl[act] = velocity

    def geoms_of(self, body: str) -> frozenset[int]:
        """Ids of the geoms attached to a body (cached: the success checks ask every step)."""
        if body not in self._geoms:
            bid = self.body_id(body)
            self._geoms[body] = frozenset(np.flatnonzero(self.model.geom_bodyid == bid).tolist())
        return self._geoms[body]

    def touching(self, geoms_a: frozenset[int], geoms_b: frozenset[int]) -> bool:
        """Whether any geom of one set is in contact with any geom of the other."""
        pairs = self.data.contact.geom  # (ncon, 2), read as one array: per-contact objects are slow
        if len(pairs) == 0:
            return False
        a = np.isin(pairs, list(geoms_a))
        b = np.isin(pairs, list(geoms_b))
        return bool(np.any((a[:, 0] & b[:, 1]) | (a[:, 1] & b[:, 0])))

    def grasped(self, body: str) -> bool:
        """Both finger pads touch the body."""
        geoms = self.geoms_of(body)
        return all(self.touching(frozenset((pad,)), geoms) for pad in self.pad_geoms)

    def step(self, n: int = S.N_SUBSTEPS) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)


def _has_joint(model: mujoco.MjModel, name: str) -> bool:
    try:
        model.joint(name)
    except KeyError:
        return False
    return True


def robot_model(name: str) -> RobotModel:
    from dsdyn.registry import lookup

    return lookup(ROBOTS, name, "robot")
