"""openpi's protocol for real, with openpi's own packages (openpi-client 0.1.2, openpi-server 0.1.0):
an openpi client against our planner server, and our runtime against an openpi server."""

import json
import socket
import threading
import time
from dataclasses import replace

import cv2
import numpy as np
import pytest

# Test dependencies, installed by `make setup` (scripts/setup.sh) beside the dev extras.
from openpi_client import msgpack_numpy
from openpi_client.action_chunk_broker import ActionChunkBroker
from openpi_client.websocket_client_policy import WebsocketClientPolicy
from openpi_server.websocket_policy_server import WebsocketPolicyServer

from dsdyn.configs.deploy import DeployConfig
from dsdyn.configs.evaluate import EvalConfig
from dsdyn.errors import DsdynError
from dsdyn.flow.backends import FlowSpec, make_flow
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.openpi import ClientStream, OpenpiMapping
from dsdyn.runtime.server import PlannerServer
from dsdyn.runtime.wire import WireError, pack, unpack
from dsdyn.stages import deploy, evaluate


def test_the_wire_is_openpis_msgpack_numpy_both_ways():
    message = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "s": np.float32(2.5), "n": np.int8(-3)}
    ours = unpack(msgpack_numpy.packb(message))  # openpi writes, we read
    assert ours["a"].dtype == np.float32 and np.array_equal(ours["a"], message["a"])
    assert ours["s"] == 2.5 and isinstance(ours["s"], np.float32) and ours["n"].dtype == np.int8
    theirs = msgpack_numpy.unpackb(pack(message))  # we write, openpi reads
    assert np.array_equal(theirs["a"], message["a"]) and theirs["s"] == 2.5 and theirs["n"] == -3
    with pytest.raises(WireError, match="dtype object"):  # openpi's encoding of an object array
        unpack(
            msgpack_numpy.packb({"x": {b"__ndarray__": True, b"data": b"", b"dtype": "|O", b"shape": [0]}})
        )


@pytest.fixture(scope="module")
def served(debug_planner):
    policy = PlannerPolicy(*load_planner(debug_planner))
    server = PlannerServer(policy, port=0).start()
    yield server, policy
    server.shutdown()


def _observation(policy):
    obs = policy.blank_obs()
    return {k: obs[k] for k in (*policy.cfg.cameras, "qtarget", "gripper_cmd", "instruction", "flow")}


def test_an_openpi_client_and_its_chunk_broker_run_against_serve_planner(served):
    server, policy = served
    client = WebsocketClientPolicy(host="127.0.0.1", port=server.port)
    assert client.get_server_metadata()["planner"]["horizon"] == policy.cfg.horizon
    h = policy.cfg.horizon
    reply = client.infer(_observation(policy))
    assert reply["actions"].shape == (h, 8) and reply["actions"].dtype == np.float32
    assert reply["server_timing"]["infer_ms"] > 0

    broker = ActionChunkBroker(client, action_horizon=h)
    before = server.requests
    steps = [broker.infer(_observation(policy))["actions"] for _ in range(h + 1)]
    assert server.requests - before == 2  # one chunk for H steps, then the next
    assert all(a.shape == (8,) for a in steps)

    bad = _observation(policy)
    del bad["front"]
    with pytest.raises(RuntimeError, match="no front"):  # our error reaches openpi's client as text
        client.infer(bad)
    assert client.infer(_observation(policy))["actions"].shape == (h, 8)  # the connection stays up


class _Stub:
    """A served policy that records what it is asked and plans a small move of joint 1."""

    def __init__(self, horizon: int):
        self.horizon, self.seen = horizon, []

    def infer(self, obs: dict) -> dict:
        self.seen.append(obs)
        actions = np.zeros((self.horizon, 8), np.float32)
        actions[:, 0], actions[:, 7] = 0.002, 1.0
        return {"actions": actions}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def openpi_server():
    stub, port = _Stub(horizon=6), _free_port()
    server = WebsocketPolicyServer(stub, host="127.0.0.1", port=port, metadata={"name": "stub"})
    threading.Thread(target=server.serve_forever, daemon=True).start()
    for _ in range(100):  # until it listens
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.1).close()
            break
        except OSError:
            time.sleep(0.05)
    return stub, f"openpi://127.0.0.1:{port}"


@pytest.mark.parametrize("method", ["pi05", "vlash"])
def test_deploy_runs_a_policy_served_by_openpi(openpi_server, method, tmp_path):
    stub, url = openpi_server
    cfg = DeployConfig(
        planner=url,
        method=method,
        task="conveyor_pick",
        duration_s=1.0,
        execute=3,
        summary=tmp_path / "s.json",
    )
    seen = len(stub.seen)
    summary = deploy.run(cfg)
    assert summary["chunks"] >= 2 and summary["planner_errors"] == 0 and summary["method"] == method
    asked = stub.seen[seen + 1]  # after the blank request that measures the chunk length
    assert asked["observation/image"].shape == (224, 224, 3) and asked["observation/image"].dtype == np.uint8
    from dsdyn.dynbench.env import DynBenchEnv

    instruction = DynBenchEnv("conveyor_pick", cameras=()).reset(seed=cfg.seed)[0]["instruction"]
    assert asked["observation/state"].shape == (8,) and asked["prompt"] == instruction


def test_eval_runs_a_policy_served_by_openpi(openpi_server, tmp_path):
    stub, url = openpi_server
    seen = len(stub.seen)
    cfg = EvalConfig(
        method="naive", planner=url, tasks=("rolling_ball",), episodes=1, delays=(0, 2), out=tmp_path
    )
    out = evaluate.run(cfg)
    results = json.loads((out / "results.json").read_text())
    assert len(results["episodes"]) == 2 and results["planner"] == url
    # After the blank request, each episode asks for a chunk about every K steps (eval's --execute).
    expected = sum(e["steps"] / cfg.execution(e["delay"]) for e in results["episodes"])
    assert len(stub.seen) - seen - 1 >= 0.8 * expected
    with pytest.raises(DsdynError, match="cannot do"):
        evaluate.run(replace(cfg, method="rtc", out=tmp_path / "rtc"))


def test_what_an_openpi_policy_cannot_do_is_refused_in_one_line(openpi_server, tmp_path):
    _, url = openpi_server
    base = DeployConfig(planner=url, task="conveyor_pick", duration_s=1.0)
    with pytest.raises(DsdynError, match="cannot do: run pi05, naive, dynamicvla or vlash"):
        deploy.run(replace(base, method="rtc"))
    with pytest.raises(DsdynError, match="motion stream"):
        deploy.run(replace(base, method="dsdyn-no-refiner"))
    with pytest.raises(DsdynError, match="cannot use the openpi policy server"):
        deploy.run(replace(base, method="pi05", planner=f"openpi://127.0.0.1:{_free_port()}"))


def test_our_own_requests_still_work(served):
    server, policy = served
    reply = unpack(server.answer(pack({"obs": _observation(policy), "delay": 1, "execute": 2})))
    assert reply["actions"].shape == (policy.cfg.horizon, 8)
    assert "error" in unpack(server.answer(pack({"obs": "not a map"})))


LIBERO = {"front": "observation/image", "wrist": "observation/wrist_image"}


def _moving_square(size: int, x: int) -> np.ndarray:
    frame = np.full((size, size, 3), 30, np.uint8)
    frame[size // 3 : size // 3 + size // 4, x : x + size // 4] = (220, 180, 40)
    return frame


def _libero_request(policy, x: int, **extra) -> dict:
    """What a LIBERO-style openpi client sends: 224 px images, the 8-number state, the prompt."""
    frame = cv2.resize(_moving_square(policy.cfg.image_size, x), (224, 224), interpolation=cv2.INTER_NEAREST)
    request = {LIBERO[c]: frame for c in policy.cfg.cameras}
    request.update({"observation/state": np.r_[np.zeros(7), 1.0].astype(np.float32), "prompt": "pick it"})
    return {**request, **extra}


def _flow_of(policy, x0: int, x1: int) -> np.ndarray:
    """The flow extract-flow computes between the two frames as the server sees them (resized back)."""
    cfg, mapping = policy.cfg, OpenpiMapping()
    a, b = (mapping.observation(_libero_request(policy, x), cfg.image_size)["front"] for x in (x0, x1))
    return make_flow(FlowSpec(cfg.flow_method, cfg.flow_quality, cfg.flow_stride, cfg.flow_max_speed))(a, b)


def test_serve_planner_computes_the_motion_stream_for_a_plain_openpi_client(served):
    server, policy = served
    assert policy.cfg.uses_flow  # the full planner: a request without flow used to be refused
    client = WebsocketClientPolicy(host="127.0.0.1", port=server.port)  # one connection: one stream
    client.infer(_libero_request(policy, 10))  # the first frame: nothing to compare with yet
    policy.reset(7)
    served_actions = client.infer(_libero_request(policy, 13))["actions"]

    flow = _flow_of(policy, 10, 13)
    assert np.abs(flow).max() > 1  # the square moved: the flow is not zero
    expected = OpenpiMapping().observation(_libero_request(policy, 13), policy.cfg.image_size)
    expected = policy.check_obs({**expected, "flow": {c: flow for c in policy.cfg.cameras}})
    policy.reset(7)
    assert np.allclose(served_actions, policy.infer(expected)["actions"], atol=1e-5)

    # The previous frame sent under an extra key gives the same answer on a fresh connection.
    other = WebsocketClientPolicy(host="127.0.0.1", port=server.port)
    previous = _libero_request(policy, 10)
    extra = {f"{LIBERO[c]}_previous": previous[LIBERO[c]] for c in policy.cfg.cameras}
    policy.reset(7)
    assert np.allclose(
        other.infer(_libero_request(policy, 13, **extra))["actions"], served_actions, atol=1e-5
    )

    with pytest.raises(RuntimeError, match="observation/state must hold 8 numbers"):
        client.infer({**_libero_request(policy, 13), "observation/state": np.zeros(7, np.float32)})


def test_a_client_stream_scales_flow_by_the_gap_and_starts_over_on_reset(debug_planner):
    policy = PlannerPolicy(*load_planner(debug_planner))
    stride = policy.cfg.flow_stride
    stream = ClientStream(policy.cfg)
    first = stream.observation(_libero_request(policy, 10))
    assert all(not np.any(f) for f in first["flow"].values())  # no previous frame: zero flow
    assert np.array_equal(first["past"]["front"], first["front"])
    over_the_stride = stream.observation(_libero_request(policy, 14))["flow"]["front"]
    stream.observation(_libero_request(policy, 10, reset=True))  # a new episode: starts over
    twice_the_stride = stream.observation(_libero_request(policy, 14, steps_since_previous=2 * stride))
    assert np.allclose(twice_the_stride["flow"]["front"], over_the_stride / 2, atol=1e-6)
    assert np.allclose(over_the_stride, _flow_of(policy, 10, 14), atol=1e-6)
    after_reset = stream.observation(_libero_request(policy, 18, reset=True))["flow"]["front"]
    assert not np.any(after_reset)
    with pytest.raises(ValueError, match="steps_since_previous must be a whole number"):
        stream.observation(_libero_request(policy, 18, steps_since_previous=0))


@pytest.fixture(scope="module")
def estimating_planner(debug_planner_cfg, tmp_path_factory):
    """The headline recipe's design: the full variant with the estimate head (a few steps)."""
    from dsdyn.configs.train_planner import planner_config
    from dsdyn.stages import train_planner

    c = debug_planner_cfg
    out = tmp_path_factory.mktemp("planner") / "estimate"
    cfg = planner_config("debug", head="estimate", data=c.data, cache_dir=c.cache_dir, out=out)
    return train_planner.run(replace(cfg, steps=4, eval_every=4))


def test_the_estimating_full_planner_answers_an_openpi_client_sending_the_measured_robot(estimating_planner):
    policy = PlannerPolicy(*load_planner(estimating_planner))
    assert policy.cfg.estimates_objects and policy.cfg.uses_flow
    server = PlannerServer(policy, port=0).start()
    try:
        client = WebsocketClientPolicy(host="127.0.0.1", port=server.port)
        with pytest.raises(RuntimeError, match="measured robot state, but the observation has no qpos"):
            client.infer(_libero_request(policy, 10))
        robot = {
            "qpos": np.zeros(7, np.float32),
            "gripper": np.ones(1, np.float32),
            "ee_pos": np.zeros(3, np.float32),
        }
        for x in (10, 13):
            actions = client.infer(_libero_request(policy, x, **robot))["actions"]
            assert actions.shape == (policy.cfg.horizon, 8) and np.all(np.isfinite(actions))
    finally:
        server.shutdown()


class _SevenJoints(_Stub):
    """A served policy of another robot: 7 action columns, not DynBench's 8."""

    def infer(self, obs: dict) -> dict:
        return {"actions": super().infer(obs)["actions"][:, :7]}


def test_a_server_answering_the_wrong_action_size_is_refused_before_any_episode(tmp_path):
    port = _free_port()
    server = WebsocketPolicyServer(_SevenJoints(horizon=6), host="127.0.0.1", port=port, metadata={})
    threading.Thread(target=server.serve_forever, daemon=True).start()
    for _ in range(100):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.1).close()
            break
        except OSError:
            time.sleep(0.05)
    cfg = EvalConfig(
        method="naive",
        planner=f"openpi://127.0.0.1:{port}",
        tasks=("rolling_ball",),
        episodes=1,
        out=tmp_path / "e",
    )
    with pytest.raises(DsdynError, match=r"must reply \{'actions': \(H, 8 or more\) numbers\}, not \(6, 7\)"):
        evaluate.run(cfg)
    assert not (tmp_path / "e" / "results.json").exists()
