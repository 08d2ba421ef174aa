"""Scene building blocks shared by the DynBench tasks, as MJCF snippets.

The world: the robot's base at the origin on a table whose top is z = 0, the work area in front of it
(x 0.3..0.75 m). Everything is drawn with primitive shapes, no textures or shadows (the fast render
profile: coarse tessellation of spheres, capsules and cylinders, which is what dominates
the cost of a 64x64 frame on a CPU), in saturated colours so that moving targets stand out at 64x64.

Moving targets come in three kinds:
- a conveyor belt: a static box with MuJoCo's `surfacevel`, carrying whatever touches it;
- a mover: a body floating 1 mm above the table (gravity compensated) on x/y slide joints driven by
  velocity actuators, so objects placed on it are carried by real friction;
- rolling objects: free bodies given an initial rolling velocity.
"""

from __future__ import annotations

import math

BELT_X = 0.5
BELT_TOP = 0.03
BELT_HALF = (0.07, 0.6, BELT_TOP / 2)


def world_xml(objects: str, actuators: str = "", front_camera: str = "") -> str:
    """The full scene MJCF around a task's objects (the robot is attached separately)."""
    camera = (
        front_camera or '<camera name="front" pos="0.95 0 0.55" xyaxes="0 1 0 -0.743 0 0.669" fovy="58"/>'
    )
    return f"""
<mujoco model="dynbench">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{{dt}}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual>
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="6" numquads="1"/>
    <global offwidth="256" offheight="256"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <default>
    <!-- collision bits: 1 objects, 2 robot, 4 movers, 8 static world; movers never touch the table -->
    <default class="object"><geom contype="1" conaffinity="11" friction="1 0.01 0.0005" condim="4" solref="0.005 1"/></default>
    <default class="mover"><geom contype="4" conaffinity="3" friction="1 0.01 0.0005" condim="4" solref="0.005 1"/></default>
    <default class="static"><geom contype="8" conaffinity="3"/></default>
  </default>
  <worldbody>
    <light pos="0.5 0 2" dir="0 0 -1" directional="false" castshadow="false" diffuse="0.4 0.4 0.4"/>
    <geom name="table" class="static" type="plane" size="1.5 1.5 1.0" rgba="0.55 0.47 0.38 1"/>
    {camera}
    {objects}
  </worldbody>
  <actuator>{actuators}</actuator>
</mujoco>
"""


def belt(name: str = "belt") -> str:
    """A conveyor belt along y at x = BELT_X; its speed is set on `geom_surfacevel` at reset.

    The compiled speed must be non-zero: MuJoCo only enables surface velocity for models that use it.
    """
    hx, hy, hz = BELT_HALF
    return (
        f'<geom name="{name}" class="static" type="box" size="{hx} {hy} {hz}" pos="{BELT_X} 0 {hz}"'
        f' rgba="0.12 0.12 0.12 1" friction="1.2 0.01 0.0005" surfacevel="0 0.1 0 0 0 0"/>'
        f'<geom class="static" type="box" size="0.006 {hy} 0.012" pos="{BELT_X - hx - 0.006} 0 {BELT_TOP}"'
        f' rgba="0.6 0.6 0.62 1"/>'
        f'<geom class="static" type="box" size="0.006 {hy} 0.012" pos="{BELT_X + hx + 0.006} 0 {BELT_TOP}"'
        f' rgba="0.6 0.6 0.62 1"/>'
    )


def free_box(name: str, half: float, rgba: str, mass: float = 0.05, pos: str = "0 0 -1") -> str:
    """A free cube."""
    return (
        f'<body name="{name}" pos="{pos}"><freejoint name="{name}_free"/>'
        f'<geom name="{name}" class="object" type="box" size="{half} {half} {half}" mass="{mass}" rgba="{rgba}"/>'
        "</body>"
    )


def free_ball(name: str, radius: float, rgba: str, mass: float = 0.05) -> str:
    """A free sphere (rolls without slipping on the table)."""
    return (
        f'<body name="{name}" pos="0 0 -1"><freejoint name="{name}_free"/>'
        f'<geom name="{name}" class="object" type="sphere" size="{radius}" mass="{mass}" rgba="{rgba}"'
        ' condim="6" friction="1 0.005 0.00002"/>'
        "</body>"
    )


def ring_walls(
    name: str,
    inner: float,
    height: float,
    thickness: float,
    rgba: str,
    n: int = 8,
    cls: str = "mover",
    base: bool = True,
) -> str:
    """Walls (and a floor) of an open cup or container of the given inner radius, as boxes."""
    geoms = []
    side = 2 * (inner + thickness / 2) * math.tan(math.pi / n) + thickness * 0.6
    for k in range(n):
        a = 2 * math.pi * k / n
        r = inner + thickness / 2
        qw, qz = math.cos(a / 2), math.sin(a / 2)
        geoms.append(
            f'<geom name="{name}_wall{k}" class="{cls}" type="box" size="{thickness / 2} {side / 2} {height / 2}"'
            f' pos="{r * math.cos(a):.5f} {r * math.sin(a):.5f} {height / 2}" quat="{qw:.5f} 0 0 {qz:.5f}"'
            f' rgba="{rgba}"/>'
        )
    if base:
        geoms.append(
            f'<geom name="{name}_floor" class="{cls}" type="cylinder" size="{inner + thickness} 0.004"'
            f' pos="0 0 0.004" rgba="{rgba}"/>'
        )
    return "".join(geoms)


def mover(name: str, geoms: str, mass: float = 2.0) -> str:
    """A body sliding over the table on x/y joints, driven by velocity actuators (see `mover_actuators`)."""
    return (
        f'<body name="{name}" pos="0 0 0.001" gravcomp="1">'
        f'<joint name="{name}_x" type="slide" axis="1 0 0" damping="0"/>'
        f'<joint name="{name}_y" type="slide" axis="0 1 0" damping="0"/>'
        f'<inertial pos="0 0 0.02" mass="{mass}" diaginertia="0.01 0.01 0.01"/>'
        f"{geoms}</body>"
    )


def mover_actuators(name: str) -> str:
    """Velocity servos of a mover's two slide joints (ctrl is m/s)."""
    return "".join(
        f'<velocity name="{name}_{ax}" joint="{name}_{ax}" kv="400" ctrlrange="-1 1" forcerange="-200 200"/>'
        for ax in "xy"
    )
