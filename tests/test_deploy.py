"""profile and deploy: the wire format, the planner server, the real-time controller, recordings."""

import json
import threading
import time
import urllib.request

import numpy as np
import pytest
from websockets.sync.client import connect

from dsdyn.configs.deploy import DeployConfig
from dsdyn.configs.profile import ProfileConfig
from dsdyn.errors import DsdynError
from dsdyn.io.checkpoints import load_planner
from dsdyn.io.episodes import read_episode
from dsdyn.models.planner import PlannerConfig
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.methods import METHODS
from dsdyn.runtime.planners import AsyncPlanner, RemotePlanner, Request
from dsdyn.runtime.realtime import DualStreamController
from dsdyn.runtime.robot import dynbench_limits, safe_action
from dsdyn.runtime.server import PlannerServer
from dsdyn.runtime.wire import WireError, pack, unpack
from dsdyn.stages import deploy, profile


def test_wire_round_trip_and_refusals():
    msg = {
        "a": np.arange(6, dtype=np.float32).reshape(2, 3),
        "b": {"c": np.array([1, 2], np.uint8)},
        "s": "x",
    }
    back = unpack(pack(msg))
    assert back["a"].dtype == np.float32 and np.array_equal(back["a"], msg["a"]) and back["s"] == "x"
    assert np.array_equal(back["b"]["c"], [1, 2])
    with pytest.raises(WireError, match="not a msgpack"):
        unpack(b"\xc1garbage")
    bad = pack({"__ndarray__": True, "data": b"\x00" * 5, "dtype": "<f4", "shape": [2]})
    with pytest.raises(WireError, match="does not fit"):
        unpack(bad)
    with pytest.raises(WireError, match="not accepted"):
        unpack(pack({"__ndarray__": True, "data": b"", "dtype": "|O", "shape": [0]}))


def test_safe_action_keeps_rates_and_joint_limits():
    limits = dynbench_limits()
    q = limits["joint_upper"] - 0.001
    action = np.r_[np.full(7, 1.0), 2.0]
    safe = safe_action(action, q, limits)
    assert np.all(q + safe[:7] <= limits["joint_upper"] + 1e-6) and safe[7] == 1.0
    assert np.all(safe[:7] <= limits["action_high"][:7])


@pytest.fixture(scope="module")
def policy(debug_planner):
    return PlannerPolicy(*load_planner(debug_planner))


@pytest.fixture()
def server(policy):
    srv = PlannerServer(policy, port=0, max_message=200_000).start()
    yield srv
    srv.shutdown()


def test_server_client_round_trip_on_loopback(server, policy):
    url = f"ws://127.0.0.1:{server.port}"
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=5) as r:
        assert r.status == 200
    client = RemotePlanner(url)
    try:
        assert client.cfg == policy.cfg  # the planner's config travels in the metadata
        assert client.submit(Request(0, 1, policy.blank_obs()))
        assert not client.submit(Request(0, 1, policy.blank_obs()))  # one in flight at a time
        reply = client.wait(10)
        assert reply.error is None and reply.actions.shape == (policy.cfg.horizon, 8)
        assert (
            np.all(np.isfinite(reply.actions)) and reply.server_ms > 0 and reply.latency_ms >= reply.server_ms
        )
    finally:
        client.close()


def test_malformed_and_oversized_messages_get_error_replies(server, policy):
    with connect(f"ws://127.0.0.1:{server.port}") as ws:
        assert unpack(ws.recv(timeout=5))["kind"] == "dsdyn.planner-server/1"
        ws.send(b"\xc1 not msgpack")
        assert "not a msgpack" in unpack(ws.recv(timeout=5))["error"]
        ws.send(b"\x00" * 300_000)
        assert "exceeds the limit" in unpack(ws.recv(timeout=5))["error"]
        obs = policy.blank_obs()
        obs["front"] = np.zeros((3, 3, 3), np.uint8)
        ws.send(pack({"obs": obs}))
        assert "front must be uint8 of shape" in unpack(ws.recv(timeout=5))["error"]
        ws.send(pack({"obs": policy.blank_obs()}))  # still serving
        assert unpack(ws.recv(timeout=5))["actions"].shape == (policy.cfg.horizon, 8)
    assert server.errors == 3


def test_server_refuses_bad_delays_and_non_finite_plans(server, policy):
    obs = policy.blank_obs()
    for request, message in (
        ({"obs": obs, "delay": -3}, "delay must be an integer in 0.."),
        ({"obs": obs, "delay": 10**9}, "delay must be an integer in 0.."),
        ({"obs": obs, "execute": 0}, "execute must be an integer in 1.."),
        (
            {"obs": obs, "previous": np.full((2, 8), np.nan, np.float32)},
            "the client's plan, not the checkpoint",
        ),
        ({"obs": obs, "previous": np.zeros((2, 3), np.float32)}, "(n, 8) chunk"),
    ):
        assert message in unpack(server.answer(pack(request)))["error"]
    assert server.errors == 5
    ok = unpack(server.answer(pack({"obs": obs, "delay": 1, "previous": np.zeros((3, 8), np.float32)})))
    assert ok["actions"].shape == (policy.cfg.horizon, 8)


def test_client_reconnects_after_the_server_restarts(policy):
    """A lost connection fails one request (the fast loop holds meanwhile); the next one reconnects."""
    first = PlannerServer(policy, port=0).start()
    port = first.port
    client = RemotePlanner(f"ws://127.0.0.1:{port}", timeout_s=5)
    try:
        client.submit(Request(0, 1, policy.blank_obs()))
        assert client.wait(10).error is None
        first.shutdown()
        client.submit(Request(1, 1, policy.blank_obs()))
        lost = client.wait(10)
        assert lost.actions is None and "connection lost" in lost.error and client.disconnects == 1
        second = PlannerServer(policy, port=port).start()
        try:
            client.submit(Request(2, 1, policy.blank_obs()))
            back = client.wait(10)
            assert back.error is None and back.actions.shape == (policy.cfg.horizon, 8)
            assert client.disconnects == 1
        finally:
            second.shutdown()
    finally:
        client.close()


def test_a_missing_server_is_a_clear_error():
    with pytest.raises(DsdynError, match="cannot reach the planner server.*serve-planner"):
        RemotePlanner("ws://127.0.0.1:9", connect_attempts=2)


class StallingPlanner(AsyncPlanner):
    """Answers the first request with a recognisable chunk, then never again."""

    def __init__(self, cfg: PlannerConfig):
        self.cfg, self.release = cfg, threading.Event()
        self.calls = 0
        super().__init__()

    def _infer(self, request):
        self.calls += 1
        if self.calls > 1:
            self.release.wait()
        chunk = np.zeros((self.cfg.horizon, 8), np.float32)
        chunk[:, 0] = 0.01 * (1 + np.arange(self.cfg.horizon))  # action i moves joint 0 by 0.01 (i + 1)
        chunk[:, 7] = 0.5
        return chunk, 1.0


class FakeRobot:
    def __init__(self, size: int):
        self.sent = []
        self.obs = {c: np.zeros((size, size, 3), np.uint8) for c in ("front", "wrist")}
        self.obs.update(qtarget=np.zeros(7, np.float32), gripper_cmd=np.ones(1, np.float32), instruction="x")

    def start(self):
        pass

    def observe(self):
        return self.obs

    def act(self, action):
        self.sent.append(action)

    def limits(self):
        return dynbench_limits()


def test_a_stalled_planner_makes_the_arm_hold(policy):
    cfg = policy.cfg
    planner = StallingPlanner(cfg)
    robot = FakeRobot(cfg.image_size)
    controller = DualStreamController(robot, planner, METHODS["dsdyn-no-refiner"], execute=3)
    controller.recent_latency.append(1.0)  # a fast planner: d = 1
    try:
        controller.tick()  # step 0: nothing planned yet; the request goes out
        deadline = time.monotonic() + 5
        while planner.busy and time.monotonic() < deadline:
            time.sleep(0.01)
            if planner._replies.qsize():
                break
        for _ in range(12):
            controller.tick()
    finally:
        planner.release.set()
        planner.close()
    joint0 = [round(float(a[0]), 3) for a in robot.sent]
    # Step 0 holds; the chunk asked at step 0 with d = 1 covers steps 1..3 (K = 3), its actions 1..3
    # (the delay-1 step is index 0 of the chunk); then the second request stalls and the arm holds.
    assert joint0[0] == 0.0 and joint0[1:4] == [0.01, 0.02, 0.03]
    assert all(v == 0.0 for v in joint0[4:]) and controller.stats.underruns == len(joint0) - 4
    assert all(a[7] == 1.0 for a in robot.sent[4:])  # holding keeps the last gripper command
    assert controller.stats.chunks == 1 and controller.stats.startup_holds == 1


def test_deploy_runs_in_real_time_and_records_an_episode(debug_planner, tmp_path):
    cfg = DeployConfig(
        task="rolling_ball",
        seed=1_000_000,
        planner=str(debug_planner),
        method="dsdyn-no-refiner",
        duration_s=1.5,
        execute=3,
        stop_on_done=False,
        record=tmp_path / "run.mcap",
        record_rerun=tmp_path / "run.rrd",
        summary=tmp_path / "summary.json",
    )
    summary = deploy.run(cfg)
    # (The loop's rate is a benchmark figure, benchmarks/deploy_loop.py, not something to time here.)
    assert summary["steps"] >= 10 and summary["chunks"] >= 2 and summary["planner_errors"] == 0
    assert summary["steps"] == summary["sim_steps"] - summary["late_sim_steps"]
    assert summary["method"] == "dsdyn-no-refiner" and summary["scheme"] == "future"  # what ran, named
    assert json.loads((tmp_path / "summary.json").read_text())["steps"] == summary["steps"]
    ep = read_episode(tmp_path / "run.mcap")
    assert (
        len(ep) == summary["steps"] and ep.meta["source"] == "deploy" and ep.summary["deploy"]["chunks"] >= 2
    )
    import rerun.chunk

    entities = {c.entity_path for c in rerun.chunk.RrdReader(tmp_path / "run.rrd").stream()}
    assert {"/camera/front", "/scene/ball", "/scene/link7"} <= entities  # images and the 3D scene
    with pytest.raises(DsdynError, match="one task"):
        deploy.run(DeployConfig(task="all", planner=str(debug_planner)))
    with pytest.raises(DsdynError, match="--hz and --duration must be positive"):
        deploy.run(DeployConfig(planner=str(debug_planner), hz=0))
    with pytest.raises(DsdynError, match="unknown robot 'real'"):
        deploy.run(DeployConfig(robot="real", planner=str(debug_planner)))


def test_profile_times_every_module(debug_planner, tmp_path):
    out = profile.run(
        ProfileConfig(planner=debug_planner, task="rolling_ball", iters=8, warmup=2, out=tmp_path / "p")
    )
    report = json.loads((out / "profile.json").read_text())
    modules = report["modules"]
    expected = set(profile.MODULES) - {"refiner_total"}
    assert expected <= set(modules) and all(m["n"] == 8 for m in modules.values())
    assert (
        modules["planner_path"]["median"] >= modules["planner_total"]["median"] > modules["prefix"]["median"]
    )
    assert report["derived"]["planner_delay_steps"] >= 1
    assert (
        "| planner_total |" in (out / "profile.md").read_text()
        and (out / "profile.png").stat().st_size > 1000
    )
    assert (out / "manifest.json").exists()
    with pytest.raises(DsdynError, match="already exists"):
        profile.run(ProfileConfig(planner=debug_planner, out=out))
    with pytest.raises(DsdynError, match="no planner checkpoint"):
        profile.run(ProfileConfig(planner=tmp_path / "none", out=tmp_path / "q"))
    assert not (tmp_path / "q").exists()


def test_ctrl_c_ends_a_deploy_run_cleanly_with_a_whole_recording(debug_planner, tmp_path):
    import os
    import signal

    recorded = {"stop_on_done": False, "record": tmp_path / "run.mcap"}
    cfg = DeployConfig(
        task="rolling_ball",
        planner=str(debug_planner),
        method="dsdyn-no-refiner",
        duration_s=30.0,
        execute=3,
        **recorded,
    )
    before = signal.getsignal(signal.SIGINT)  # default_int_handler, or SIG_IGN under nohup
    timer = threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    summary = deploy.run(cfg)
    timer.join()
    assert summary["interrupted"] and summary["steps"] < 30 * 30
    ep = read_episode(tmp_path / "run.mcap")
    assert len(ep) == summary["steps"] and ep.summary["ended_by"] == "interrupted"
    assert signal.getsignal(signal.SIGINT) is before  # the caller's handler is put back
