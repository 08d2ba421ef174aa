"""What every DynBench task and scripted expert shares.

A task describes its objects (MJCF), samples an episode's initial conditions from a seeded RNG, puts
them into the simulator, keeps its movers moving, and judges success from simulator state. Its
expert is a state machine over privileged state that predicts where the target will be and steers
the tool centre point (TCP) there through `Reacher`, a damped-least-squares IK on the commanded
joint targets.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import mujoco
import numpy as np

from dsdyn.dynbench import spec as S
from dsdyn.dynbench.robot import HOME_QPOS
from dsdyn.dynbench.sim import Sim

TABLE_Z = 0.0
LATEST = "v1"
"""The DynBench version every command runs unless a task is named with another (`conveyor_pick-v0`)."""


class Task:
    """A DynBench task: objects, episode sampling, success and diagnostics."""

    name: ClassVar[str]
    """The task, the same in every version (what planners and datasets key their tasks by)."""
    version: ClassVar[str] = "v0"
    """The DynBench version whose episode distribution `sample` (and `before_step`) draws."""
    gym_id: ClassVar[str]
    instructions: ClassVar[tuple[str, ...]]
    time_limit: ClassVar[int]
    """Episode length limit in control steps."""
    success_hold: ClassVar[int] = 3
    """Consecutive successful steps that end an episode."""
    tracked: ClassVar[tuple[str, ...]]
    """Bodies whose pose and velocity form the privileged object state."""
    moving: ClassVar[str]
    """The body whose motion makes the task dynamic (the moving target)."""
    milestone: ClassVar[str] = "grasped"
    """The diagnostic term that reaches 1 once the task's first stage is done: the moving object
    caught, or for tasks that start with the object in hand, carried over the moving target. Eval
    reports how often it was reached, which tells failing to catch from failing after."""
    demo_noise: ClassVar[float] = 0.6
    """generate-demos' default DART noise for this task (a fraction of the joint-delta bound): 0.6
    gave the image planner 8.9 points over 0.3; the precise placements keep 0.3, where at 0.6 the
    expert fails half its episodes and the full planner lost 18.2 points (docs/experiments.md)."""
    start_qpos: ClassVar[np.ndarray] = HOME_QPOS
    start_gripper: ClassVar[float] = 1.0

    @property
    def id(self) -> str:
        """The name commands take and reports use: the task's name in the latest version, else
        name-version (`conveyor_pick-v0`)."""
        return self.name if self.version == LATEST else f"{self.name}-{self.version}"

    def objects_xml(self) -> str:
        raise NotImplementedError

    def actuators_xml(self) -> str:
        return ""

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        """Initial conditions of one episode (JSON-serialisable)."""
        raise NotImplementedError

    def reset(self, sim: Sim, params: dict[str, Any]) -> None:
        """Put the sampled initial conditions into the simulator (the arm is already placed)."""
        raise NotImplementedError

    def before_step(self, sim: Sim, params: dict[str, Any]) -> None:
        """Called before each control step; tasks with scripted motion drive it here."""

    def success(self, sim: Sim, params: dict[str, Any]) -> bool:
        raise NotImplementedError

    def diagnostics(self, sim: Sim, params: dict[str, Any]) -> dict[str, float]:
        """Named diagnostic terms (distances, grasped, ...), logged each step."""
        return {}

    def potential(self, d: dict[str, float]) -> float:
        """Progress through the task, read from `diagnostics` (so recorded episodes have it too): the
        stage reached (0 reaching the object, 1 holding it, 2 placed) plus `closeness` to that stage's
        goal. The refiner's optional potential-based reward shaping (Ng et al., 1999) is its change."""
        raise NotImplementedError

    def expert(self, sim: Sim, params: dict[str, Any]) -> Expert:
        raise NotImplementedError

    def object_state(self, sim: Sim) -> np.ndarray:
        """Privileged state: per tracked body, position (3), quaternion (4), linear velocity (3)."""
        parts = [np.concatenate([sim.body_pos(b), sim.body_quat(b), sim.body_vel(b)]) for b in self.tracked]
        return np.concatenate(parts).astype(np.float32)

    context_dim: ClassVar[int] = 0
    """Length of `context`."""

    def context(self, params: dict[str, Any]) -> np.ndarray:
        """What the episode fixes about its objects beyond their poses (for a policy on state, which
        cannot see colours): conveyor_sort's cube colours; empty for the other tasks."""
        return np.zeros(0, np.float32)


PROGRESS_SCALE = 0.1
"""Distance (m) from a stage's goal at which `closeness` reaches 0: the last 10 cm, where catching and
placing are decided."""


def closeness(distance: float) -> float:
    """1 at a stage's goal, falling linearly to 0 at PROGRESS_SCALE away and beyond."""
    return max(0.0, 1.0 - distance / PROGRESS_SCALE)


def staged(reach: float, held: float, remaining: float) -> float:
    """A pick's potential: closeness to the object until it is held (`held` 1), then 1 plus closeness
    to the goal (`remaining` metres away)."""
    return 1.0 + closeness(remaining) if held else closeness(reach)


SPEED_KEYS = ("speed", "velocity")
"""The episode parameters that set how fast objects move (every task names them so)."""


def scale_speeds(params: Any, scale: float) -> Any:
    """`params` with every value under a SPEED_KEYS key (numbers or lists of them, at any depth)
    multiplied by `scale`: the difficulty axis of the latency study."""
    if isinstance(params, dict):
        return {
            k: (_scaled(v, scale) if k in SPEED_KEYS else scale_speeds(v, scale)) for k, v in params.items()
        }
    return params


def _scaled(value: Any, scale: float) -> Any:
    return [_scaled(v, scale) for v in value] if isinstance(value, list) else float(value) * scale


def top_down(yaw: float) -> np.ndarray:
    """Rotation matrix of a TCP pointing straight down, fingers closing along (sin yaw, -cos yaw, 0)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def yaw_of(quat: np.ndarray) -> float:
    """Heading of a body's x axis in the table plane."""
    w, x, y, z = quat
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class Reacher:
    """Turns a desired TCP pose into a bounded joint-target delta (damped least squares).

    IK runs on the commanded joint targets, not the measured joints, so consecutive actions form a
    smooth trajectory; a null-space pull toward the home posture keeps the arm away from its limits.
    """

    def __init__(self, sim: Sim, speed: float = 0.7, damping: float = 0.02):
        self.sim = sim
        self.data = mujoco.MjData(sim.model)
        self.speed = speed
        self.damping = damping
        self._jacp = np.zeros((3, sim.model.nv))
        self._jacr = np.zeros((3, sim.model.nv))

    def tcp_pose(self, qtarget: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and rotation matrix at the given joint configuration."""
        self.data.qpos[self.sim.arm_qpos_adr] = qtarget
        mujoco.mj_kinematics(self.sim.model, self.data)
        mujoco.mj_comPos(self.sim.model, self.data)
        site = self.sim.tcp_site
        return self.data.site_xpos[site].copy(), self.data.site_xmat[site].reshape(3, 3).copy()

    def delta(
        self,
        qtarget: np.ndarray,
        pos: np.ndarray,
        rot: np.ndarray,
        velocity: np.ndarray | None = None,
        speed: float | None = None,
    ) -> np.ndarray:
        """Joint-target delta moving the TCP toward (pos, rot), following `velocity` (m/s) if given."""
        cur_pos, cur_rot = self.tcp_pose(qtarget)
        step = pos - cur_pos
        limit = (speed or self.speed) * S.CONTROL_DT
        dist = np.linalg.norm(step)
        if dist > limit:
            step *= limit / dist
        if velocity is not None:
            step = step + np.asarray(velocity) * S.CONTROL_DT
        quat_cur, quat_des, rot_err = np.empty(4), np.empty(4), np.empty(3)
        mujoco.mju_mat2Quat(quat_cur, cur_rot.ravel())
        mujoco.mju_mat2Quat(quat_des, rot.ravel())
        mujoco.mju_subQuat(rot_err, quat_des, quat_cur)  # in the current frame
        rot_err = cur_rot @ rot_err
        angle = np.linalg.norm(rot_err)
        if angle > 0.12:
            rot_err *= 0.12 / angle
        mujoco.mj_jacSite(self.sim.model, self.data, self._jacp, self._jacr, self.sim.tcp_site)
        jac = np.vstack([self._jacp, self._jacr])[:, self.sim.arm_dof_adr]  # (6, 7)
        err = np.concatenate([step, rot_err * 0.8])
        jjt = jac @ jac.T + self.damping**2 * np.eye(6)
        pinv = jac.T @ np.linalg.inv(jjt)
        dq = pinv @ err
        dq += (np.eye(7) - pinv @ jac) @ (0.05 * (HOME_QPOS - qtarget))
        scale = np.max(np.abs(dq) / S.JOINT_DELTA_MAX)
        return dq / max(scale, 1.0)


class Expert:
    """A scripted policy over privileged state. `act` returns one action per control step."""

    def __init__(self, task: Task, sim: Sim, params: dict[str, Any]):
        self.task, self.sim, self.params = task, sim, params
        self.reach = Reacher(sim)
        self.phase = "start"
        self.phase_steps = 0

    def goto(self, phase: str) -> None:
        self.phase, self.phase_steps = phase, 0

    def act(self, qtarget: np.ndarray) -> np.ndarray:
        """Action for the current step, given the commanded joint targets."""
        self.phase_steps += 1
        return self.policy(qtarget)

    def policy(self, qtarget: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def move(self, qtarget: np.ndarray, pos, rot, gripper: float, velocity=None, speed=None) -> np.ndarray:
        dq = self.reach.delta(qtarget, np.asarray(pos, dtype=float), rot, velocity, speed)
        return np.concatenate([dq, [gripper]]).astype(np.float32)

    def nearest_yaw(self, yaw: float, qtarget: np.ndarray) -> float:
        """Of yaw and yaw + pi (the gripper is symmetric), the one closest to the current heading."""
        _, rot = self.reach.tcp_pose(qtarget)
        current = math.atan2(rot[1, 0], rot[0, 0])
        best = yaw
        for cand in (yaw, yaw + math.pi, yaw - math.pi):
            if abs(_wrap(cand - current)) < abs(_wrap(best - current)):
                best = cand
        return current + _wrap(best - current)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class PickPlace(Expert):
    """Intercept a moving object from above, grasp it, lift it, then (optionally) bring it to a moving
    goal and release it there.

    Phases: approach -> descend -> close -> lift [-> carry -> lower -> release -> retreat]. Tasks that
    start with the object in hand begin at `carry`. Targets are extrapolated at their measured
    velocity over the time the arm needs to get there, and the TCP follows the target's velocity while
    it descends, closes, lowers and releases, so the fingers meet the object (and the object its goal)
    where it will be rather than where it was. A picked object that is out of the fingers for
    `regrasp_steps` steps of lift, carry or lower (a missed grasp, or a policy's states when the expert
    labels them) sends the expert back to `approach`.
    """

    target: str = ""
    """Body to pick (empty when the task starts with the object in hand)."""
    hover: float = 0.10
    grasp_offset: float = 0.004
    """TCP height above the object's centre when grasping (m)."""
    lift_height: float = 0.16
    close_steps: int = 8
    release_steps: int = 8
    align_tolerance: float = 0.012
    first_phase: str = "approach"
    held: str = ""
    """Body carried to the goal (defaults to `target`); its slip in the fingers is corrected for."""
    regrasp_steps: int = 5

    def __init__(self, task: Task, sim: Sim, params: dict[str, Any]):
        super().__init__(task, sim, params)
        self.phase = self.first_phase
        self.lift_from = sim.tcp_pos
        self.slip = np.zeros(3)
        self.ungrasped = 0
        """Consecutive steps of lift, carry or lower with the picked object out of the fingers."""

    @property
    def lag(self) -> float:
        """Servo tracking lag the expert leads its targets by (s): the robot's."""
        return self.sim.robot.tracking_lag

    # --- what tasks override ---------------------------------------------------------------
    def grasp_yaw(self) -> float:
        """Heading the fingers' x axis should take when grasping."""
        return 0.0

    def goal(self, horizon: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Where the TCP should release the object, `horizon` seconds ahead, and that goal's velocity."""
        return None

    def carry_yaw(self) -> float:
        return self.grasp_yaw()

    def steered(self) -> np.ndarray:
        """The point of the held object brought onto the goal (the default: the body's origin)."""
        return self.sim.body_pos(self.held or self.target)

    def released(self) -> bool:
        """Whether the release at the goal is over (the default: after `release_steps`)."""
        return self.phase_steps >= self.release_steps

    def release(self, qtarget: np.ndarray, pos: np.ndarray, rot: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Action while releasing at the goal; the default opens the gripper."""
        return self.move(qtarget, pos, rot, 1.0, velocity=vel, speed=0.35)

    # --- the state machine -----------------------------------------------------------------
    def predicted(self, body: str, horizon: float) -> tuple[np.ndarray, np.ndarray]:
        pos, vel = self.sim.body_pos(body), self.sim.body_vel(body).copy()
        vel[2] = 0.0
        return pos + vel * horizon, vel

    def eta(self, point: np.ndarray) -> float:
        return min(np.linalg.norm((point - self.sim.tcp_pos)[:2]) / self.reach.speed + 0.1, 1.0)

    def policy(self, qtarget: np.ndarray) -> np.ndarray:
        tcp = self.sim.tcp_pos
        if self.target and self.phase in ("lift", "carry", "lower"):
            self.ungrasped = 0 if self.sim.grasped(self.target) else self.ungrasped + 1
            if self.ungrasped >= self.regrasp_steps:
                self.ungrasped = 0
                self.goto("approach")
        if self.phase in ("approach", "descend", "close"):
            return self._pick(qtarget, tcp)
        if self.phase == "lift":
            rot = top_down(self.nearest_yaw(self.carry_yaw(), qtarget))
            if self.goal(0.0) is not None and tcp[2] > self.lift_from[2] + self.hover * 0.8:
                self.goto("carry")
            return self.move(qtarget, self.lift_from + [0, 0, self.lift_height], rot, 0.0, speed=0.4)
        return self._place(qtarget, tcp)

    def _pick(self, qtarget: np.ndarray, tcp: np.ndarray) -> np.ndarray:
        rot = top_down(self.nearest_yaw(self.grasp_yaw(), qtarget))
        now, vel = self.predicted(self.target, self.lag)
        if self.phase == "approach":
            aim, _ = self.predicted(self.target, self.lag + self.eta(now))
            goal = aim + [0, 0, self.hover]
            if np.linalg.norm((now - tcp)[:2]) < self.align_tolerance and abs(tcp[2] - goal[2]) < 0.03:
                self.goto("descend")
            return self.move(qtarget, goal, rot, 1.0, velocity=vel)
        goal = now + [0, 0, self.grasp_offset]
        if self.phase == "descend" and tcp[2] - goal[2] < 0.008:
            self.goto("close")
        if self.phase == "close" and self.phase_steps >= self.close_steps:
            self.lift_from = tcp.copy()
            self.goto("lift")
        # Open only while descending: the step that switches from close to lift keeps the grip.
        gripper = 1.0 if self.phase == "descend" else 0.0
        return self.move(qtarget, goal, rot, gripper, velocity=vel, speed=0.35)

    def _place(self, qtarget: np.ndarray, tcp: np.ndarray) -> np.ndarray:
        rot = top_down(self.nearest_yaw(self.carry_yaw(), qtarget))
        now, vel = self.goal(self.lag)
        # Objects slip a little in the fingers: steer the held object, not the TCP, onto the goal
        # (measured while carrying; once released the object no longer follows the hand).
        if self.phase in ("carry", "lower") and (self.held or self.target):
            self.slip[:2] = (tcp - self.steered())[:2]
        slip = self.slip
        now = now + slip
        if self.phase == "carry":
            aim, _ = self.goal(self.lag + self.eta(now))
            target = aim + slip + [0, 0, self.hover]
            if np.linalg.norm((now - tcp)[:2]) < self.align_tolerance and abs(tcp[2] - target[2]) < 0.03:
                self.goto("lower")
            return self.move(qtarget, target, rot, 0.0, velocity=vel)
        if self.phase == "lower":
            if tcp[2] - now[2] < 0.008:
                self.goto("release")
            return self.move(qtarget, now, rot, 0.0, velocity=vel, speed=0.3)
        if self.phase == "release":
            if self.released():
                self.goto("retreat")
            return self.release(qtarget, now, rot, vel)
        return self.move(qtarget, now + [0, 0, self.hover], rot, 1.0, velocity=vel, speed=0.3)


def start_holding(sim: Sim, body: str, half_width: float, offset=(0.0, 0.0, 0.0), quat=(1, 0, 0, 0)) -> None:
    """Put a free body between the fingers (at the TCP plus `offset`) and let the grip settle."""
    mujoco.mj_forward(sim.model, sim.data)
    sim.data.qpos[sim.finger_qpos_adr] = half_width + 0.001
    sim.set_free(body, sim.tcp_pos + np.asarray(offset), quat)
    sim.command(sim.data.ctrl[sim.arm_act], 0.0)
    sim.step(40)


def roll_velocity(speed: float, heading: float, radius: float) -> tuple[list[float], list[float]]:
    """Linear and angular velocity of an object rolling without slipping along `heading` on the table."""
    vx, vy = speed * math.cos(heading), speed * math.sin(heading)
    # Rolling along v means turning about z x v, at |v| / r.
    return [vx, vy, 0.0], [-vy / radius, vx / radius, 0.0]
