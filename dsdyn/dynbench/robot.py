"""The Franka Panda models DynBench can use.

`panda` (default) is our own model: the arm's published modified Denavit-Hartenberg parameters and
joint limits, primitive shapes (capsules, boxes) that render in about a millisecond on a CPU,
joint-position servos and a parallel gripper whose fingers are coupled by an equality.
`menagerie` loads the MuJoCo Menagerie Panda through the `mujoco-menagerie` package (or a folder
named by MENAGERIE_ROOT), for users who have it; its visual meshes are hidden so rendering stays fast.

Both come out as an `MjSpec` with the same names for what the rest of DynBench uses: joints
`joint1..7`, arm actuators `actuator1..7`, a gripper actuator `gripper`, finger pad geoms
`left_pad`/`right_pad`, the hand body `hand`, the TCP site `tcp` (between the finger pads) and the
wrist camera `wrist`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from dsdyn.dynbench import spec as S
from dsdyn.errors import DsdynError

# Modified DH (Craig) rows from Franka: (a_{i-1}, d_i, alpha_{i-1}) for joints 1..7, then the flange.
PANDA_DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
FLANGE_D = 0.107
HAND_TO_TCP = 0.1034
LINK_MASS = (3.0, 3.0, 2.4, 2.4, 2.7, 1.6, 0.6)
LINK_RADIUS = (0.06, 0.06, 0.055, 0.055, 0.05, 0.045, 0.04)
# kp as in the Menagerie Panda; kv = kp / 10.
JOINT_KP = (4500, 4500, 3500, 3500, 2000, 2000, 2000)
JOINT_FORCE = (87, 87, 87, 87, 12, 12, 12)

HOME_QPOS = np.array([0.0, -0.35, 0.0, -2.4, 0.0, 2.05, math.pi / 4])
"""Joint configuration every task starts near: gripper pointing down above the table."""


def _dh_frame(a: float, d: float, alpha: float) -> tuple[str, str]:
    """Body pos and quat (as MJCF strings) of a modified-DH frame relative to its parent."""
    pos = (a, -d * math.sin(alpha), d * math.cos(alpha))
    quat = (math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0)
    return " ".join(f"{v:.6g}" for v in pos), " ".join(f"{v:.6g}" for v in quat)


def _vec(v) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def panda_xml() -> str:
    """MJCF of our primitive-shape Panda (a standalone model with the arm mounted at the origin)."""
    rows = list(PANDA_DH)
    next_offsets = []
    for a, d, alpha in rows[1:]:
        next_offsets.append((a, -d * math.sin(alpha), d * math.cos(alpha)))
    next_offsets.append((0.0, 0.0, FLANGE_D))

    body = ""
    closing = ""
    for i, ((a, d, alpha), nxt) in enumerate(zip(rows, next_offsets)):
        n = i + 1
        pos, quat = _dh_frame(a, d, alpha)
        r = LINK_RADIUS[i]
        geoms = (
            f'<geom class="link" type="cylinder" size="{r:.3g} {r:.3g}" mass="{LINK_MASS[i] * 0.4:.3g}"'
            f' rgba="{"0.95 0.95 0.95 1" if n % 2 else "0.25 0.25 0.28 1"}"/>'
        )
        if np.linalg.norm(nxt) > 1e-3:
            geoms += (
                f'<geom class="link" type="capsule" fromto="0 0 0 {_vec(nxt)}" size="{r * 0.85:.3g}"'
                f' mass="{LINK_MASS[i] * 0.6:.3g}" rgba="0.9 0.9 0.9 1"/>'
            )
        else:
            geoms += (
                f'<geom class="link" type="sphere" size="{r * 0.9:.3g}" mass="{LINK_MASS[i] * 0.6:.3g}"/>'
            )
        lo, hi = S.JOINT_LOWER[i], S.JOINT_UPPER[i]
        body += (
            f'<body name="link{n}" pos="{pos}" quat="{quat}" gravcomp="1">'
            f'<joint name="joint{n}" range="{lo} {hi}"/>{geoms}'
        )
        closing += "</body>"
    hand = f"""
      <body name="hand" pos="0 0 {FLANGE_D}" quat="0.9238795 0 0 -0.3826834" gravcomp="1">
        <geom class="link" type="box" size="0.025 0.1 0.03" pos="0 0 0.03" mass="0.6" rgba="0.95 0.95 0.95 1"/>
        <geom class="link" type="cylinder" size="0.04 0.01" pos="0 0 0.0" mass="0.1" rgba="0.2 0.2 0.2 1"/>
        <site name="tcp" pos="0 0 {HAND_TO_TCP}" size="0.005" rgba="1 0 0 0.5" group="4"/>
        <camera name="wrist" pos="0.07 0 0.04" xyaxes="0 1 0 0.966 0 0.259" fovy="80"/>
        <body name="left_finger" pos="0 0 0.0584" gravcomp="1">
          <joint name="finger_left" class="finger" axis="0 1 0"/>
          <geom class="link" type="box" size="0.01 0.008 0.018" pos="0 0.012 0.018" mass="0.01" rgba="0.2 0.2 0.2 1"/>
          <geom name="left_pad" class="pad" type="box" size="0.011 0.006 0.02" pos="0 0.006 0.045"/>
        </body>
        <body name="right_finger" pos="0 0 0.0584" gravcomp="1">
          <joint name="finger_right" class="finger" axis="0 -1 0"/>
          <geom class="link" type="box" size="0.01 0.008 0.018" pos="0 -0.012 0.018" mass="0.01" rgba="0.2 0.2 0.2 1"/>
          <geom name="right_pad" class="pad" type="box" size="0.011 0.006 0.02" pos="0 -0.006 0.045"/>
        </body>
      </body>"""
    actuators = "".join(
        f'<position name="actuator{n}" joint="joint{n}" kp="{kp}" kv="{kp / 10:g}" '
        f'ctrlrange="{S.JOINT_LOWER[n - 1]} {S.JOINT_UPPER[n - 1]}" forcerange="-{f} {f}"/>'
        for n, (kp, f) in enumerate(zip(JOINT_KP, JOINT_FORCE), start=1)
    )
    return f"""
<mujoco model="dsdyn_panda">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="panda">
      <joint armature="0.1" damping="1"/>
      <default class="link"><geom contype="2" conaffinity="0" group="2"/></default>
      <default class="pad">
        <geom contype="2" conaffinity="0" friction="1.5 0.05 0.001" condim="4" rgba="0.15 0.15 0.15 1"
              solref="0.005 1" group="2" mass="0.005"/>
      </default>
      <default class="finger"><joint type="slide" range="0 {S.FINGER_MAX_OPENING}" armature="0.01" damping="5"/></default>
    </default>
  </default>
  <worldbody>
    <body name="link0" childclass="panda">
      <geom class="link" type="cylinder" fromto="0 0 0 0 0 0.28" size="0.07" rgba="0.95 0.95 0.95 1"/>
      {body}{hand}{closing}
    </body>
  </worldbody>
  <equality>
    <joint joint1="finger_left" joint2="finger_right" solref="0.005 1"/>
  </equality>
  <actuator>
    {actuators}
    <position name="gripper" joint="finger_left" kp="5000" kv="40" ctrlrange="0 {S.FINGER_MAX_OPENING}" forcerange="-30 30"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="{_vec(HOME_QPOS)} 0.04 0.04"/>
  </keyframe>
</mujoco>
"""


def _panda_spec() -> mujoco.MjSpec:
    return mujoco.MjSpec.from_string(panda_xml())


def _menagerie_dir() -> Path:
    root = os.environ.get("MENAGERIE_ROOT")
    if root:
        path = Path(root) / "franka_emika_panda"
    else:
        try:
            import mujoco_menagerie  # type: ignore[import-not-found]
        except ImportError as exc:
            raise RobotUnavailable(
                "robot 'menagerie' needs the mujoco-menagerie package (pip install mujoco-menagerie) "
                "or MENAGERIE_ROOT pointing at a folder holding franka_emika_panda/; use --robot panda"
            ) from exc
        try:
            path = Path(mujoco_menagerie.get("franka_emika_panda").path())
        except Exception as exc:  # the package downloads on first use and fails offline
            raise RobotUnavailable(
                f"mujoco-menagerie could not provide franka_emika_panda ({exc}); set MENAGERIE_ROOT or use --robot panda"
            ) from exc
    if not (path / "panda.xml").is_file():
        raise RobotUnavailable(
            f"no panda.xml in {path}; set MENAGERIE_ROOT to a Menagerie checkout or use --robot panda"
        )
    return path


def _menagerie_spec() -> mujoco.MjSpec:
    """The Menagerie Panda renamed to our conventions; collision meshes drawn, visual meshes hidden."""
    spec = mujoco.MjSpec.from_file(str(_menagerie_dir() / "panda.xml"))
    spec.compiler.meshdir = (
        str(_menagerie_dir() / spec.compiler.meshdir) if spec.compiler.meshdir else str(_menagerie_dir())
    )
    hand = spec.body("hand")
    hand.add_site(name="tcp", pos=[0, 0, HAND_TO_TCP], size=[0.005, 0, 0], group=4)
    hand.add_camera(name="wrist", pos=[0.07, 0, 0.04], xyaxes=[0, 1, 0, 0.966, 0, 0.259], fovy=80)
    for geom in spec.geoms:
        if geom.contype == 0 and geom.conaffinity == 0:
            geom.group = 5  # visual mesh: hidden by the fast render profile
        else:
            geom.group = 2
    spec.actuator("actuator8").name = "gripper"
    for name, side in (("left_finger", "left_pad"), ("right_finger", "right_pad")):
        body = spec.body(name)
        body.add_geom(
            name=side,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.011, 0.006, 0.02],
            pos=[0, 0, 0.045],
            contype=2,
            conaffinity=0,
            friction=[1.5, 0.05, 0.001],
            condim=4,
            group=2,
        )
    return spec


class RobotUnavailable(DsdynError):
    """The requested robot model cannot be loaded on this machine."""


@dataclass(frozen=True)
class RobotModel:
    """A robot DynBench can place in its scenes."""

    name: str
    build: Callable[[], mujoco.MjSpec]
    gripper_ctrl_scale: float
    """Actuator control value for a fully open gripper (ctrl = command * scale)."""
    tracking_lag: float
    """How far (s) the scripted experts lead a moving target for this arm's servos: tuned per robot
    on the experts' success (benchmarks/expert_success.py --robot)."""


ROBOTS: dict[str, RobotModel] = {
    "panda": RobotModel("panda", _panda_spec, S.FINGER_MAX_OPENING, tracking_lag=0.08),
    # The Menagerie servos track more tightly: with the built-in arm's 0.08 s lead its experts
    # overshoot moving targets (conveyor_sort 64%, moving_insert 77% over 100 seeds).
    "menagerie": RobotModel("menagerie", _menagerie_spec, 255.0, tracking_lag=0.0),
}
