"""Round-trip latency of openpi's own client (`openpi_client.WebsocketClientPolicy`) against
`dsdyn deploy serve-planner`, beside a dsdyn request to the same server in the same run.

    python benchmarks/openpi_roundtrip.py --planner CKPT [--n 200]

The server runs in this process on a thread (loopback), as `serve-planner` does; every request
carries one observation of the planner's cameras. Saves benchmarks/results/openpi_roundtrip.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from openpi_client.websocket_client_policy import WebsocketClientPolicy
from websockets.sync.client import connect

from dsdyn.io.checkpoints import load_planner
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.server import PlannerServer
from dsdyn.runtime.wire import pack, unpack

RESULTS = Path(__file__).parent / "results" / "openpi_roundtrip.json"


def stats(ms: list[float]) -> dict[str, float]:
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--planner", required=True)
    parser.add_argument("--n", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = PlannerPolicy(*load_planner(args.planner))
    server = PlannerServer(policy, port=0).start()
    blank = policy.blank_obs()
    obs = {k: blank[k] for k in (*policy.cfg.cameras, "qtarget", "gripper_cmd", "instruction")}
    obs.update({k: blank[k] for k in ("flow", "past", "qpos", "gripper", "ee_pos") if k in blank})

    client = WebsocketClientPolicy(host="127.0.0.1", port=server.port)
    openpi, server_ms = [], []
    for i in range(args.n + 10):  # the first 10 warm up
        start = time.perf_counter()
        reply = client.infer(obs)
        if i >= 10:
            openpi.append((time.perf_counter() - start) * 1e3)
            server_ms.append(reply["server_timing"]["infer_ms"])

    dsdyn = []
    with connect(f"ws://127.0.0.1:{server.port}", max_size=None, compression=None) as ws:
        ws.recv()  # metadata
        for i in range(args.n + 10):
            start = time.perf_counter()
            ws.send(pack({"obs": obs}))
            unpack(ws.recv())
            if i >= 10:
                dsdyn.append((time.perf_counter() - start) * 1e3)
    server.shutdown()
    result = {
        "planner": str(args.planner),
        "planner_config": {k: getattr(policy.cfg, k) for k in ("inputs", "head", "variant", "horizon")},
        "requests": args.n,
        "openpi_client": stats(openpi),
        "dsdyn_request": stats(dsdyn),
        "server_infer": stats(server_ms),
        "openpi_over_dsdyn_median": float(np.median(openpi) / np.median(dsdyn)),
        "note": "loopback, server thread in the same process, torch at 1 thread",
    }
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
