"""A LeRobot policy as the slow stream: serve a `lerobot-train` checkpoint over openpi's websocket
protocol, which `dsdyn eval --planner openpi://HOST:PORT` and `dsdyn deploy run` speak, so dsdyn's
latency schemes run on it like on any planner. Run inside the LeRobot side environment
(scripts/lerobot_env.sh, with websockets, msgpack and openpi-client added).

    .lerobot-env/bin/python benchmarks/lerobot_serve.py CHECKPOINT [--port 8000] [--cameras front,wrist]

A request is what `OpenpiMapping` sends (openpi's LIBERO keys): `observation/image` (front) and
`observation/wrist_image` (224 px uint8), `observation/state` (8) and `prompt`; the reply is
{"actions": (chunk, 8), "server_timing": {"infer_ms"}}, the policy's whole chunk unnormalised.
openpi's protocol rather than LeRobot's own async inference (gRPC, the client owns the schedule):
here dsdyn's runtime decides when to ask and how a chunk enters the queue, the point of the study.
"""

from __future__ import annotations

import argparse
import time
import traceback

import numpy as np
import torch
import torch.nn.functional as F
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies import get_policy_class, make_pre_post_processors
from openpi_client import msgpack_numpy
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import serve

KEYS = {"front": "observation/image", "wrist": "observation/wrist_image"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    args = parser.parse_args()
    torch.set_num_threads(1)

    cfg = PreTrainedConfig.from_pretrained(args.checkpoint)
    policy = get_policy_class(cfg.type).from_pretrained(args.checkpoint).eval()
    pre, post = make_pre_post_processors(
        policy.config,
        pretrained_path=args.checkpoint,
        preprocessor_overrides={"device_processor": {"device": "cpu"}},
        postprocessor_overrides={"device_processor": {"device": "cpu"}},
    )
    images = {k: v.shape for k, v in policy.config.image_features.items()}  # key -> (3, H, W)
    print(
        f"serving {cfg.type} from {args.checkpoint} on ws://{args.host}:{args.port}; images {images}",
        flush=True,
    )

    def observation(request: dict) -> dict:
        batch = {
            "observation.state": torch.as_tensor(np.asarray(request["observation/state"], np.float32))[None]
        }
        for key, (_, h, w) in images.items():
            camera = key.rsplit(".", 1)[1]
            image = torch.as_tensor(np.asarray(request[KEYS[camera]])).permute(2, 0, 1).float()[None] / 255
            batch[key] = F.interpolate(image, size=(h, w), mode="area")
        batch["task"] = str(request.get("prompt", ""))
        return batch

    def handle(ws) -> None:
        ws.send(msgpack_numpy.packb({"name": f"lerobot {cfg.type}", "checkpoint": args.checkpoint}))
        try:
            answer(ws)
        except ConnectionClosed:  # a client that ends without a close frame (an eval worker exiting)
            pass

    def answer(ws) -> None:
        for message in ws:
            try:
                start = time.perf_counter()
                with torch.no_grad():
                    chunk = policy.predict_action_chunk(pre(observation(msgpack_numpy.unpackb(message))))
                    actions = torch.stack([post(chunk[:, i]) for i in range(chunk.shape[1])], 1)[0]
                infer_ms = (time.perf_counter() - start) * 1e3
                ws.send(
                    msgpack_numpy.packb(
                        {
                            "actions": actions.numpy().astype(np.float32),
                            "server_timing": {"infer_ms": infer_ms},
                        }
                    )
                )
            except Exception:  # openpi's servers answer a failure with its traceback, as text
                ws.send(traceback.format_exc())

    with serve(handle, args.host, args.port, compression=None, max_size=None) as server:
        server.serve_forever()


if __name__ == "__main__":
    main()
