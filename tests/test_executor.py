"""Chunk execution under simulated latency: which chunk's action runs at each step, per scheme."""

import numpy as np
import pytest

from dsdyn.dynbench import spec as S
from dsdyn.errors import DsdynError
from dsdyn.flow import FlowSpec, make_flow
from dsdyn.io import read_episode
from dsdyn.runtime.executor import ChunkExecutor, Schedule
from dsdyn.runtime.live_flow import LiveFlow

H = 8
MID = (S.JOINT_LOWER + S.JOINT_UPPER) / 2
HOLD = np.full(8, -1.0, np.float32)


def run(scheme, delay, execute, steps=12):
    """A fake policy writes its observation step and each action's index into the chunk."""
    seen_pending = []

    def policy(obs, pending):
        seen_pending.append((obs["step"], pending[:, 0].tolist()))
        chunk = np.zeros((H, 8), np.float32)
        chunk[:, 0] = obs["step"]
        chunk[:, 1] = np.arange(H)
        return chunk

    ex = ChunkExecutor(policy, Schedule(scheme, delay, execute))
    trace = []
    for t in range(steps):
        a = ex.act(t, {"step": t}, HOLD)
        trace.append(None if a[0] == -1 else (int(a[0]), int(a[1])))
    return trace, seen_pending, ex


def test_naive_replaces_the_queue_with_a_stale_chunk():
    trace, _, ex = run("naive", delay=2, execute=4)
    assert trace == [
        None,
        None,
        (0, 0),
        (0, 1),
        (0, 2),
        (0, 3),
        (4, 0),
        (4, 1),
        (4, 2),
        (4, 3),
        (8, 0),
        (8, 1),
    ]
    assert ex.holds == 2


def test_future_hands_the_policy_the_actions_still_to_run():
    trace, pending, _ = run("future", delay=2, execute=4)
    assert trace[:8] == [None, None, (0, 0), (0, 1), (0, 2), (0, 3), (4, 0), (4, 1)]
    # At step 4 the chunk from obs 0 still has to run its actions 2 and 3 (obs field 0) before arrival.
    assert pending[0] == (0, []) and pending[1] == (4, [0.0, 0.0])


def test_sync_holds_while_thinking():
    trace, _, ex = run("sync", delay=2, execute=4)
    assert trace == [None, None, (0, 0), (0, 1), (0, 2), (0, 3), None, None, (6, 0), (6, 1), (6, 2), (6, 3)]
    assert ex.holds == 4


def test_streaming_drops_the_stale_prefix():
    trace, _, _ = run("streaming", delay=2, execute=4)
    assert trace == [
        None,
        None,
        (0, 2),
        (0, 3),
        (2, 2),
        (2, 3),
        (4, 2),
        (4, 3),
        (6, 2),
        (6, 3),
        (8, 2),
        (8, 3),
    ]


@pytest.mark.parametrize("scheme", ["sync", "naive", "future", "streaming"])
def test_without_latency_every_scheme_acts_from_the_first_step(scheme):
    trace, _, ex = run(scheme, delay=0, execute=3, steps=7)
    assert None not in trace and ex.holds == 0
    expected = {"streaming": [(t, 0) for t in range(7)]}.get(
        scheme, [(0, 0), (0, 1), (0, 2), (3, 0), (3, 1), (3, 2), (6, 0)]
    )
    assert trace == expected


def test_bad_schedules_and_chunks_are_clear_errors():
    with pytest.raises(DsdynError, match="Did you mean 'naive'"):
        Schedule("naiv")
    with pytest.raises(DsdynError, match="execution horizon K .execute. of at least as many"):
        Schedule("naive", delay=5, execute=3)
    ex = ChunkExecutor(lambda obs, pending: np.zeros((2, 8)), Schedule("naive", 0, 4))
    with pytest.raises(DsdynError, match="chunk of shape"):
        ex.act(0, {}, HOLD)
    nan = ChunkExecutor(lambda obs, pending: np.full((8, 8), np.nan), Schedule("naive", 0, 4))
    with pytest.raises(DsdynError, match="non-finite"):
        nan.act(0, {}, HOLD)


def test_live_flow_matches_extract_flow(tiny_dataset):
    episode = read_episode(next(tiny_dataset.rglob("*.mcap")))
    spec = FlowSpec()
    live = LiveFlow(spec, ("front",))
    streamed = np.stack([live.update({"front": frame})["front"] for frame in episode.images["front"]])
    assert np.array_equal(streamed, make_flow(spec).sequence(episode.images["front"]))


def test_rtc_runs_every_action_at_its_planned_step_and_hands_over_the_plan():
    trace, pending, _ = run("rtc", delay=2, execute=4)
    assert trace == [
        None,
        None,
        (0, 2),
        (0, 3),
        (0, 4),
        (0, 5),
        (4, 2),
        (4, 3),
        (4, 4),
        (4, 5),
        (8, 2),
        (8, 3),
    ]
    # At step 4 the rest of chunk 0 (its actions 4..7) is the plan the new chunk inpaints toward.
    assert pending[1] == (4, [0.0, 0.0, 0.0, 0.0])


# --- eval and deploy run one scheduling core -------------------------------------------------------
class _MarkerPolicy:
    """A deterministic stand-in for `PlannerPolicy`: each action records the observation's step, its
    index in the chunk, how much it was handed to inpaint toward and the (rolled-forward) state."""

    def __init__(self, cfg):
        self.cfg = cfg

    def reset(self, seed):
        """Nothing random to reseed."""

    def infer(self, obs, previous=None, delay=0, execute=1):
        h = self.cfg.horizon
        chunk = np.zeros((h, 8), np.float32)
        chunk[:, 0] = 1e-3 * obs["step"]
        chunk[:, 1] = 1e-3 * np.arange(h)
        chunk[:, 2] = 1e-3 * (0 if previous is None else len(previous))
        chunk[:, 3] = 0.1 * (obs["qtarget"][0] - MID[0])  # what roll-forward made of the state
        chunk[:, 7] = obs["step"] % 2
        if previous is not None and len(previous):
            chunk[: min(delay, len(previous))] = previous[:delay]
        return {"actions": chunk}


class _IntegratingRobot:
    """Integrates the commanded state as DynBenchEnv does; the observation carries the step."""

    def __init__(self):
        self.qtarget, self.gripper, self.step = MID.astype(np.float32), 1.0, 0

    def start(self):
        pass

    def observe(self):
        return {
            "step": self.step,
            "front": np.zeros((8, 8, 3), np.uint8),
            "qtarget": self.qtarget.copy(),
            "gripper_cmd": np.array([self.gripper], np.float32),
            "instruction": "x",
        }

    def act(self, action):
        self.qtarget = self.qtarget + action[:7]
        self.gripper = float(action[7] > 0.5)
        self.step += 1

    def limits(self):
        from dsdyn.runtime.robot import dynbench_limits

        return dynbench_limits()


class _ClockedPlanner:
    """The slow stream on a simulated clock: the reply to a request made at step t is there at step
    t + d, and says it took the latency that makes the controller measure d."""

    def __init__(self, policy, controller_step, latency_ms):
        self.policy, self.cfg, self.now, self.latency_ms = policy, policy.cfg, controller_step, latency_ms
        self.busy, self.request = False, None

    def submit(self, request):
        self.busy, self.request = True, request
        return True

    def poll(self):
        from dsdyn.runtime.planners import Reply

        r = self.request
        if r is None or self.now() < r.step + r.delay:
            return None
        self.busy, self.request = False, None
        actions = self.policy.infer(r.obs, previous=r.previous, delay=r.delay, execute=r.execute)["actions"]
        return Reply(r, actions, latency_ms=self.latency_ms)


@pytest.mark.parametrize("method", ["pi05", "naive", "dynamicvla", "rtc", "vlash"])
@pytest.mark.parametrize("delay", [1, 3])
def test_eval_and_deploy_send_the_same_actions(method, delay):
    from dsdyn.models.planner import PlannerConfig
    from dsdyn.runtime.agent import PlannerAgent
    from dsdyn.runtime.methods import METHODS
    from dsdyn.runtime.realtime import DualStreamController

    cfg = PlannerConfig(variant="base", cameras=("front",), image_size=8, horizon=8)
    execute, steps = 3, 20

    agent = PlannerAgent(METHODS[method], _MarkerPolicy(cfg), delay, execute)
    agent.reset(0)
    robot, evaluated = _IntegratingRobot(), []
    for t in range(steps):
        obs = robot.observe()
        evaluated.append(agent.act(t, obs, float(obs["gripper_cmd"][0])))
        robot.act(evaluated[-1])

    robot = _IntegratingRobot()
    period_ms = 1e3 / S.CONTROL_HZ
    latency = (delay - 0.5) * period_ms / 1.2  # p90 x (1 + margin 0.2), rounded up: d steps
    controller = None
    planner = _ClockedPlanner(_MarkerPolicy(cfg), lambda: controller.step, latency)
    controller = DualStreamController(robot, planner, METHODS[method], execute=execute)
    controller.recent_latency.append(latency)
    deployed = [controller.tick()[1] for _ in range(steps)]

    assert controller.delay == delay
    np.testing.assert_allclose(np.array(deployed), np.array(evaluated), atol=1e-6)
    marks = [round(float(a[0]) * 1e3) for a in evaluated]
    assert len(set(marks)) > 2  # several chunks ran, not one repeated hold


def test_a_dark_frame_is_held_over_for_a_blink_but_a_lasting_change_of_light_is_accepted():
    from dsdyn.runtime.agent import DarkFrameHold

    hold = DarkFrameHold(("front",), ratio=0.6, max_hold=3)
    bright, dark = np.full((4, 4, 3), 200, np.uint8), np.full((4, 4, 3), 60, np.uint8)
    seen = [
        hold({"front": f, "qtarget": 0})["front"]
        for f in (bright, dark, dark, bright, dark, dark, dark, dark, dark)
    ]
    assert [int(f.mean()) for f in seen] == [
        200,
        200,
        200,
        200,
        200,
        200,
        200,
        60,
        60,
    ]  # 3 held, then accepted
    assert hold.frames_held == 5
    hold.reset()
    assert int(hold({"front": dark})["front"].mean()) == 60  # a dark start is no blink


def test_attention_spread_is_zero_on_one_cell_and_wide_when_uniform():
    import torch

    from dsdyn.models.planner.encoders import attention_spread

    logits = torch.zeros(1, 2, 32, 32)
    logits[0, 0, 5, 7] = 50.0  # keypoint 0 on one cell; keypoint 1 uniform over the map
    spread = attention_spread(logits, 64)[0]
    assert spread[0] < 0.01
    cells = (torch.arange(32) + 0.5) * 2.0  # the cells' centres, in pixels of the 64 x 64 image
    assert spread[1] == pytest.approx(float((2 * cells.var(unbiased=False)).sqrt()), rel=1e-4)
    logits[0, 1, 10:12, 20:22] = 50.0  # four cells, 2 px apart: 1 px from their centre in x and in y
    assert attention_spread(logits, 64)[0, 1] == pytest.approx(2**0.5, rel=1e-3)


def _target_reading(estimate: np.ndarray, spread: float, tcp) -> dict:
    from dsdyn.dynbench.tasks import TASKS
    from dsdyn.models.locate import N_SLOTS, SLOTS

    spreads = np.zeros((2, N_SLOTS), np.float32)
    spreads[0, SLOTS["dynamic_drop"][1]] = spread  # the front camera's keypoint of the container
    return {
        "instruction": TASKS["dynamic_drop"].instructions[1],
        "estimate": estimate,
        "keypoint_spread": spreads,
        "ee_pos": np.asarray(tcp, np.float32),
    }


def test_a_hidden_target_is_carried_at_its_last_velocity_and_only_for_so_long():
    from dsdyn.dynbench.spec import CONTROL_DT
    from dsdyn.models.inputs import OBJECT_DIM
    from dsdyn.models.planner import PROPRIO_DIM
    from dsdyn.runtime.agent import HiddenTargetHold

    hold = HiddenTargetHold(("front", "wrist"), spread_px=12.0, max_hold=30)
    k = PROPRIO_DIM + 10  # dynamic_drop's moving target, the container, is its second tracked body
    seen = np.zeros(OBJECT_DIM, np.float32)
    seen[k : k + 3], seen[k + 7 : k + 10] = (0.3, -0.1, 0.0), (0.0, 0.6, 0.0)  # 0.6 m/s along y
    seen[PROPRIO_DIM : PROPRIO_DIM + 3] = (0.05, 0.0, -0.02)  # the held cube: never carried
    out = hold(_target_reading(seen, 3.0, (0.5, 0.0, 0.2)), step=10)
    np.testing.assert_array_equal(out, seen)  # in view: the reading as it is
    lost = np.zeros(OBJECT_DIM, np.float32)  # what a perception that cannot see it reads: anything
    lost[k : k + 3], lost[PROPRIO_DIM : PROPRIO_DIM + 3] = (-0.4, 0.3, 0.1), (0.06, 0.0, -0.02)
    out = hold(_target_reading(lost, 20.0, (0.45, 0.05, 0.2)), step=20)  # 10 steps later, the TCP moved
    world = np.array([0.8, -0.1, 0.2]) + np.array([0.0, 0.6, 0.0]) * 10 * CONTROL_DT
    np.testing.assert_allclose(out[k : k + 3], world - (0.45, 0.05, 0.2), atol=1e-6)
    np.testing.assert_allclose(out[k + 7 : k + 10], (0.0, 0.6, 0.0))
    np.testing.assert_array_equal(out[PROPRIO_DIM : PROPRIO_DIM + 3], lost[PROPRIO_DIM : PROPRIO_DIM + 3])
    assert (hold.readings, hold.readings_held) == (2, 1)
    late = hold(_target_reading(lost, 20.0, (0.45, 0.05, 0.2)), step=41)  # 31 steps since it was seen
    np.testing.assert_array_equal(late, lost)
    hold.reset()
    np.testing.assert_array_equal(
        hold(_target_reading(lost, 20.0, (0.5, 0.0, 0.2)), step=0), lost
    )  # nothing seen yet
    with pytest.raises(ValueError, match="DynBench's instructions"):
        hold(dict(_target_reading(seen, 3.0, (0.5, 0.0, 0.2)), instruction="fetch the tea"), step=1)
    with pytest.raises(ValueError, match="reads the front camera"):
        HiddenTargetHold(("wrist",))


def test_tasks_are_named_by_each_of_their_instructions():
    from dsdyn.dynbench.tasks import TASK_OF_INSTRUCTION, TASKS

    assert len(TASK_OF_INSTRUCTION) == sum(len(cls.instructions) for cls in TASKS.values())  # none shared
    assert {TASK_OF_INSTRUCTION[text] for text in TASKS["rolling_can"].instructions} == {"rolling_can"}
