"""DynBench v1: motion that no single frame tells, v0 kept by name, and disjoint evaluation splits."""

import math

import numpy as np
import pytest

import dsdyn.dynbench  # noqa: F401  (registers the gym ids)
from dsdyn.configs.evaluate import SPLIT_SPAN, SPLITS, split_seeds
from dsdyn.dynbench import motion
from dsdyn.dynbench import spec as S
from dsdyn.dynbench.env import DynBenchEnv
from dsdyn.dynbench.tasks import TASKS, VERSIONS, make_task, resolve_tasks, task_class
from dsdyn.errors import DsdynError

V1 = sorted(TASKS)


def _movers(params: dict, task: str) -> list[tuple[float, float, float]]:
    """(start y, signed velocity along y, speed) of each moving thing an episode's parameters draw."""
    if "direction" in params:  # a belt: the leading cube
        return [(params["start_y"], params["speed"] * params["direction"], params["speed"])]
    rolls = [params[k] for k in ("green", "red")] if task == "green_ball" else [params]
    out = []
    for p in rolls:
        if "heading" in p:
            out.append((p["start"][1], p["speed"] * math.sin(p["heading"]), p["speed"]))
        else:
            out.append((p["start"][1], p["velocity"][1], float(np.hypot(*p["velocity"]))))
    return out


@pytest.mark.parametrize("name", V1)
def test_v1_direction_is_independent_of_the_start_and_speeds_span_3x(name):
    """From either half of where a target starts it goes both ways, and its speeds span 3x or more (400
    draws of a 3x range reach 2.9x);
    in v0 the start side tells the direction."""
    rng = np.random.default_rng(0)
    draws = [m for _ in range(400) for m in _movers(make_task(name).sample(rng), name)]
    for half in (lambda y: y < 0, lambda y: y >= 0):
        signs = {np.sign(v) for y, v, _ in draws if half(y)}
        assert signs == {-1.0, 1.0}, f"{name}: a start half goes one way only"
    speeds = [s for *_, s in draws]
    assert max(speeds) / min(speeds) >= 2.9, f"{name}: speeds {min(speeds):.3f}-{max(speeds):.3f} m/s"
    v0 = [m for _ in range(200) for m in _movers(make_task(f"{name}-v0").sample(rng), name)]
    assert all(np.sign(y) != np.sign(v) for y, v, _ in v0), f"{name}-v0: the start side no longer tells"


def test_versions_are_named_registered_and_resolved():
    assert set(VERSIONS) == {"v0", "v1"} and TASKS is VERSIONS["v1"]
    assert resolve_tasks("all") == list(TASKS)
    assert resolve_tasks("all-v0") == [f"{n}-v0" for n in VERSIONS["v0"]]
    assert resolve_tasks("rolling_ball-v1,rolling_ball-v0") == ["rolling_ball", "rolling_ball-v0"]
    assert task_class("rolling_ball-v0").version == "v0" and make_task("rolling_ball").version == "v1"
    assert make_task("rolling_ball-v0").name == make_task("rolling_ball").name == "rolling_ball"
    with pytest.raises(DsdynError, match="unknown DynBench version 'v7'"):
        resolve_tasks("rolling_ball-v7")
    import gymnasium as gym

    for tasks in VERSIONS.values():
        for cls in tasks.values():
            env = gym.make(cls.gym_id, cameras=())
            assert env.unwrapped.task.version == cls.version
            env.close()


def _coast(env: DynBenchEnv, body: str, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) positions and velocities of `body` while the arm holds still."""
    hold = np.r_[np.zeros(7), env.gripper_cmd].astype(np.float32)
    pos, vel = [], []
    for _ in range(steps):
        env.step(hold)
        pos.append(env.sim.body_pos(body))
        vel.append(env.sim.body_vel(body))
    return np.array(pos), np.array(vel)


def test_the_belt_changes_speed_when_its_episode_says():
    env = DynBenchEnv("conveyor_pick", cameras=())
    env.reset(seed=3)
    p = env.params
    t_change = p["change"]["time"]
    _, vel = _coast(env, "cube", int((t_change + 0.6) * S.CONTROL_HZ))
    before = vel[max(int(t_change * S.CONTROL_HZ) - 3, 5), 1]
    after = vel[-1, 1]
    assert before == pytest.approx(p["speed"] * p["direction"], abs=0.01)
    assert after == pytest.approx(p["change"]["speed"] * p["direction"], abs=0.01)


def test_a_mover_slows_under_friction_and_bounces_off_the_work_area_edge():
    env = DynBenchEnv("dynamic_stack", cameras=())
    env.reset(seed=0)
    env.params["velocity"] = [0.0, 0.12]
    env.sim.set_mover("base", [0.55, 0.2], [0.0, 0.12])
    pos, vel = _coast(env, "base", 60)
    assert pos[:, 1].max() == pytest.approx(motion.MOVER_BOX[1][1], abs=0.01)
    assert vel[0, 1] > 0.1 and vel[-1, 1] < -0.1, "no bounce at the edge"
    env = DynBenchEnv("dynamic_drop", cameras=())
    env.reset(seed=0)
    env.params |= {"velocity": [0.0, -0.1], "deceleration": 0.05}
    env.sim.set_mover("container", [0.5, 0.1], [0.0, -0.1])
    _, vel = _coast(env, "container", 45)
    assert abs(vel[-1, 1]) == pytest.approx(0.1 - 0.05 * env.sim.data.time, abs=0.01)


@pytest.mark.parametrize(("name", "body"), [("rolling_ball", "ball"), ("rolling_can", "can")])
def test_rolling_objects_bounce_off_the_side_walls(name, body):
    env = DynBenchEnv(name, cameras=())
    env.reset(seed=0)
    pos, vel = _coast(env, body, 150)
    side = np.sign(vel[0, 1])
    assert abs(pos[:, 1]).max() < motion.WALL_Y, "went through the wall"
    assert np.sign(vel[-1, 1]) == -side, "did not come back off the wall"


def test_splits_are_disjoint_for_every_task():
    """A task's episode is its seed: no seed a run can draw on one split is on another."""
    ranges = {s: split_seeds(s, 0, SPLIT_SPAN) for s in SPLITS}
    for task in resolve_tasks("all") + resolve_tasks("all-v0"):
        dev, test = (set(ranges[s]) for s in ("dev", "test"))  # the same for every task: seeds are per task
        assert not dev & test, task
    assert split_seeds("test", 5, 3) == range(SPLITS["test"] + 5, SPLITS["test"] + 8)
    with pytest.raises(ValueError, match="leaves the dev split"):
        split_seeds("dev", SPLIT_SPAN - 2, 3)
    with pytest.raises(ValueError, match="unknown split"):
        split_seeds("train", 0, 3)
    from dsdyn.configs.train_refiner import REFINER_SEED_BASE

    assert REFINER_SEED_BASE + 90_000_000 > SPLITS["test"] + SPLIT_SPAN  # the refiner's own rollouts apart
