"""openpi's protocol for real, with openpi's own packages (openpi-client 0.1.2, openpi-server 0.1.0):
an openpi client against our planner server, and our runtime against an openpi server."""

import json
import socket
import threading
import time
from dataclasses import replace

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
from dsdyn.io.checkpoints import load_planner
from dsdyn.models.policy import PlannerPolicy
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
    assert asked["observation/state"].shape == (8,) and asked["prompt"] == "grab the moving cube and lift it"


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
