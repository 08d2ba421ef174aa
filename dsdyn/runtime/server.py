"""Serving a planner's `infer` over websockets, as openpi's policy server does.

On connect the server sends its metadata (the planner's config: cameras, image size, chunk length,
flow settings). Messages are openpi's msgpack-numpy (`dsdyn.runtime.wire`). A request is either a
dsdyn map {"obs": {...}, "previous": (n, 8) or absent, "delay", "execute"} or, as openpi's
`WebsocketClientPolicy` sends it, the observation itself, in DynBench's keys or openpi's LIBERO ones
(`dsdyn.runtime.openpi`); a planner's motion stream (optical flow, the past frame) is computed here
from the frames each connection receives when a request lacks it (`ClientStream`). Either way the
reply is {"actions": (H, 8),
"timing_ms": the planner's per-part timings, "server_timing": {"infer_ms", "total_ms"}}. Anything wrong
with a request is answered {"error": "..."} (dsdyn requests) or, as openpi's server does, with a text
frame (which openpi's client raises); the connection and the server stay up either way. `GET /healthz`
answers 200. Messages above `max_message` bytes get an error reply; far larger ones (4x) close that
connection, as websockets protects memory.
"""

from __future__ import annotations

import dataclasses
import http
import logging
import threading
import time
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import ServerConnection, serve

from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.openpi import ClientStream
from dsdyn.runtime.wire import WireError, pack, unpack

log = logging.getLogger(__name__)
KIND = "dsdyn.planner-server/1"


class PlannerServer:
    """A websocket server around one PlannerPolicy (requests are served one at a time)."""

    def __init__(
        self, policy: PlannerPolicy, host: str = "127.0.0.1", port: int = 8000, max_message: int = 4 << 20
    ):
        self.policy, self.max_message = policy, max_message
        self._lock = threading.Lock()
        self.metadata = {"kind": KIND, "planner": dataclasses.asdict(policy.cfg), "max_message": max_message}
        self.requests = self.errors = 0
        self._server = serve(
            self._handle, host, port, process_request=self._health, max_size=4 * max_message, compression=None
        )
        self.host, self.port = self._server.socket.getsockname()[:2]

    def _health(self, connection: ServerConnection, request) -> Any:
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        return None

    def _handle(self, ws: ServerConnection) -> None:
        ws.send(pack(self.metadata))
        stream = ClientStream(self.policy.cfg)  # this connection's frames, for the motion stream
        try:
            for message in ws:
                ws.send(self.answer(message, stream))
        except ConnectionClosed:
            pass

    def answer(self, message: bytes | str, stream: ClientStream | None = None) -> bytes | str:
        """The reply to one request message (an error reply for anything malformed: text for an
        openpi client, an error map otherwise); `stream` is the connection's (a fresh one: no
        previous frame)."""
        start = time.perf_counter()
        self.requests += 1
        bare = False
        try:
            if len(message) > self.max_message:
                raise WireError(f"message of {len(message)} bytes exceeds the limit of {self.max_message}")
            request = unpack(message)
            if not isinstance(request, dict):
                raise WireError("a request is a map: an observation (openpi) or {'obs': observation, ...}")
            bare = "obs" not in request  # openpi's client sends the observation itself
            if not bare and not isinstance(request["obs"], dict):
                raise WireError("a request's 'obs' is a map")
            stream = stream or ClientStream(self.policy.cfg)
            obs = self.policy.check_obs(stream.observation(request if bare else request["obs"]))
            delay, execute, previous = (0, 1, None) if bare else self._schedule(request)
            with self._lock:
                infer_start = time.perf_counter()
                result = self.policy.infer(obs, previous=previous, delay=delay, execute=execute)
                infer_ms = (time.perf_counter() - infer_start) * 1e3
        except (WireError, ValueError, TypeError, KeyError, FloatingPointError) as exc:
            self.errors += 1
            return self._error(f"{type(exc).__name__}: {exc}", bare)
        except Exception as exc:  # a server never dies of one request
            self.errors += 1
            log.exception("request failed")
            return self._error(f"internal error: {type(exc).__name__}: {exc}", bare)
        total_ms = (time.perf_counter() - start) * 1e3
        return pack(
            {
                "actions": result["actions"],
                "timing_ms": result["timing_ms"],
                "server_timing": {"infer_ms": infer_ms, "total_ms": total_ms},
            }
        )

    @staticmethod
    def _error(text: str, bare: bool) -> bytes | str:
        return text if bare else pack({"error": text})

    def _schedule(self, request: dict) -> tuple[int, int, np.ndarray | None]:
        """The request's delay and execution horizon (integers within the planner's chunk) and its
        `previous` chunk (finite, (n, 8)); WireError naming the first problem otherwise."""
        h = self.policy.cfg.horizon
        delay, execute = request.get("delay", 0), request.get("execute", 1)
        for name, value, low in (("delay", delay, 0), ("execute", execute, 1)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= h:
                raise WireError(
                    f"{name} must be an integer in {low}..{h} (the planner's chunk), not {value!r}"
                )
        previous = request.get("previous")
        if previous is not None:
            previous = np.asarray(previous, np.float32)
            if previous.ndim != 2 or previous.shape[1] != 8:
                raise WireError(f"previous must be an (n, 8) chunk, not of shape {previous.shape}")
            if not np.all(np.isfinite(previous)):
                raise WireError("previous has non-finite actions (the client's plan, not the checkpoint)")
        return int(delay), int(execute), previous

    def serve_forever(self) -> None:
        self._server.serve_forever()

    def start(self) -> PlannerServer:
        """Serve from a background thread (tests, in-process use); `shutdown` stops it."""
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()
        return self

    def shutdown(self) -> None:
        self._server.shutdown()
