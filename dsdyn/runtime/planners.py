"""The slow stream of the real-time runtime: a planner answering requests on its own thread, in this
process (`LocalPlanner`), behind a dsdyn planner server (`RemotePlanner`) or behind any policy server
that speaks openpi's protocol (`OpenpiPlanner`). `submit` never blocks the fast loop; `poll` returns a
finished reply, if any."""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass, field, fields, replace

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
from websockets.sync.client import ClientConnection, connect

from dsdyn.errors import DsdynError
from dsdyn.models.planner import VARIANTS, PlannerConfig
from dsdyn.models.policy import PlannerPolicy
from dsdyn.runtime.executor import scheme
from dsdyn.runtime.methods import Method
from dsdyn.runtime.openpi import OpenpiMapping
from dsdyn.runtime.server import KIND
from dsdyn.runtime.wire import WireError, pack, unpack

log = logging.getLogger(__name__)


@dataclass
class Request:
    """What the fast loop asks for: a chunk from `obs` (state rolled forward), whose first action will
    run at control step `step + delay`."""

    step: int
    delay: int
    obs: dict
    previous: np.ndarray | None = None
    execute: int = 1
    sent: float = field(default_factory=time.monotonic)


@dataclass
class Reply:
    request: Request
    actions: np.ndarray | None
    error: str | None = None
    latency_ms: float = 0.0
    """Wall time from submit to reply, as the fast loop experiences it."""
    server_ms: float | None = None


class AsyncPlanner:
    """One blocking `_infer` at a time on a worker thread."""

    cfg: PlannerConfig

    def __init__(self):
        self._requests: queue.Queue[Request | None] = queue.Queue(maxsize=1)
        self._replies: queue.Queue[Reply] = queue.Queue()
        self.busy = False
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while (request := self._requests.get()) is not None:
            try:
                actions, server_ms = self._infer(request)
                reply = Reply(request, actions, server_ms=server_ms)
            except Exception as exc:  # reported to the fast loop, which keeps running
                reply = Reply(request, None, error=f"{type(exc).__name__}: {exc}")
            reply.latency_ms = (time.monotonic() - request.sent) * 1e3
            self._replies.put(reply)

    def _infer(self, request: Request) -> tuple[np.ndarray, float | None]:
        raise NotImplementedError

    def submit(self, request: Request) -> bool:
        """Queue a request; False (and nothing queued) while one is in flight."""
        if self.busy:
            return False
        self.busy = True
        request.sent = time.monotonic()
        self._requests.put(request)
        return True

    def poll(self) -> Reply | None:
        try:
            reply = self._replies.get_nowait()
        except queue.Empty:
            return None
        self.busy = False
        return reply

    def wait(self, timeout: float) -> Reply | None:
        """Block for the reply to the request in flight (warm-up only; the fast loop polls)."""
        try:
            reply = self._replies.get(timeout=timeout)
        except queue.Empty:
            return None
        self.busy = False
        return reply

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the worker after the request in flight, if any."""
        try:
            self._requests.put(None, timeout=timeout_s)
        except queue.Full:  # a request nobody took: the worker is stuck, and a daemon
            return
        self._thread.join(timeout_s)


class LocalPlanner(AsyncPlanner):
    """The planner in this process, on its own thread."""

    def __init__(self, policy: PlannerPolicy | OpenpiPolicy):
        self.policy, self.cfg = policy, policy.cfg
        super().__init__()

    def close(self, timeout_s: float = 5.0) -> None:
        super().close(timeout_s)
        self.policy.close()

    def _infer(self, request: Request) -> tuple[np.ndarray, float | None]:
        out = self.policy.infer(
            request.obs, previous=request.previous, delay=request.delay, execute=request.execute
        )
        return out["actions"], out["timing_ms"]["total"]


class RemotePlanner(AsyncPlanner):
    """A planner server at `url` (ws://host:port). A dropped connection is retried on the next request
    (the fast loop keeps running and holds the arm meanwhile); `disconnects` counts them."""

    def __init__(self, url: str, timeout_s: float = 10.0, connect_attempts: int = 20):
        self.url, self.timeout_s = url, timeout_s
        self.disconnects = 0
        self._ws: ClientConnection | None = None
        metadata = self._connect(connect_attempts)
        known = {f.name for f in fields(PlannerConfig)}
        raw = metadata["planner"]
        self.cfg = PlannerConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items() if k in known}
        )
        super().__init__()

    def _connect(self, attempts: int) -> dict:
        delay = 0.05
        for attempt in range(attempts):
            try:
                # Entered as a context (what websockets asks of a long-lived connection), left in close.
                ws = connect(
                    self.url, open_timeout=self.timeout_s, max_size=None, compression=None
                ).__enter__()
                metadata = unpack(ws.recv(timeout=self.timeout_s))
                if not isinstance(metadata, dict) or metadata.get("kind") != KIND:
                    ws.close()
                    raise DsdynError(f"{self.url} is not a dsdyn planner server (no {KIND} metadata)")
                self._ws = ws
                return metadata
            except (OSError, InvalidHandshake, TimeoutError, ConnectionClosed, WireError) as exc:
                if attempt == attempts - 1:
                    raise DsdynError(
                        f"cannot reach the planner server at {self.url} ({exc}); start it with "
                        "`dsdyn deploy serve-planner --planner CKPT`"
                    ) from exc
                time.sleep(delay)
                delay = min(1.0, delay * 2)
            except InvalidURI as exc:
                raise DsdynError(f"{self.url}: not a websocket address (ws://host:port)") from exc
        raise AssertionError("unreachable")

    def _infer(self, request: Request) -> tuple[np.ndarray, float | None]:
        if self._ws is None:
            self._connect(attempts=3)
        message = {"obs": request.obs, "delay": request.delay, "execute": request.execute}
        if request.previous is not None:
            message["previous"] = request.previous
        try:
            self._ws.send(pack(message))
            reply = unpack(self._ws.recv(timeout=self.timeout_s))
        except (OSError, ConnectionClosed, TimeoutError) as exc:
            self.disconnects += 1
            self._ws = None
            raise ConnectionError(f"planner connection lost ({exc}); reconnecting") from exc
        if "error" in reply:
            raise RuntimeError(f"planner server: {reply['error']}")
        return np.asarray(reply["actions"], np.float32), reply["server_timing"]["infer_ms"]

    def close(self, timeout_s: float = 5.0) -> None:
        super().close(timeout_s)
        if self._ws is not None:
            self._ws.close()


class OpenpiPolicy:
    """A policy served by openpi's `WebsocketPolicyServer` (or anything speaking its protocol) at
    `url` (openpi://host:port or ws://host:port), with `PlannerPolicy`'s `cfg` and `infer`, so eval
    runs it in place of a checkpoint and deploy on its planner thread (`LocalPlanner`). Each call sends
    the mapped observation and takes the reply's chunk; the chunk length comes from a first, blank
    request at connect. Such a policy answers observations only (no optical flow or past frame, no
    inpainting guidance): it serves variants without a motion stream, under schemes that hand it
    nothing or the rolled-forward state."""

    def __init__(
        self, url: str, method: Method, mapping: OpenpiMapping | None = None, timeout_s: float = 30.0
    ):
        variant = method.variant
        if scheme(method.scheme).hands == "plan":
            raise DsdynError(
                "this method guides the planner's denoising toward its current plan, which a policy "
                "served by openpi cannot do: run pi05, naive, dynamicvla or vlash with it"
            )
        if VARIANTS[variant].motion != "none":
            raise DsdynError(
                f"a policy served by openpi gets images, state and a prompt, not the {variant} planner's "
                "motion stream: run a method whose planner has none (pi05, naive, dynamicvla, vlash)"
            )
        self.url = "ws://" + url.removeprefix("openpi://") if url.startswith("openpi://") else url
        self.mapping, self.timeout_s = mapping or OpenpiMapping(), timeout_s
        cams = tuple(camera for _, camera in self.mapping.images)
        cfg = PlannerConfig(variant=variant, cameras=cams, image_size=self.mapping.render_size, aux_dim=0)
        try:
            self._ws = connect(self.url, open_timeout=timeout_s, max_size=None, compression=None).__enter__()
            self.metadata = unpack(self._ws.recv(timeout=timeout_s))
            chunk, _ = self._ask(PlannerPolicy.blank_obs_of(cfg))
        except (OSError, InvalidHandshake, TimeoutError, ConnectionClosed, WireError) as exc:
            raise DsdynError(f"cannot use the openpi policy server at {self.url} ({exc})") from exc
        except InvalidURI as exc:
            raise DsdynError(f"{url}: not a websocket address (openpi://host:port)") from exc
        except (ValueError, RuntimeError) as exc:
            raise DsdynError(f"the openpi policy server at {self.url}: {exc}") from exc
        self.cfg = replace(cfg, horizon=len(chunk))

    def _ask(self, obs: dict) -> tuple[np.ndarray, float | None]:
        """One round trip: the chunk and the server's own inference time (ms), when it says."""
        self._ws.send(pack(self.mapping.request(obs)))
        message = self._ws.recv(timeout=self.timeout_s)
        reply = message if isinstance(message, str) else unpack(message)
        timing = reply.get("server_timing") if isinstance(reply, dict) else None
        return self.mapping.chunk(reply), timing.get("infer_ms") if isinstance(timing, dict) else None

    def infer(self, obs: dict, previous: np.ndarray | None = None, delay: int = 0, execute: int = 1) -> dict:
        """{'actions': (H, 8), 'timing_ms': {'total': the server's inference time, else the round trip}}."""
        if previous is not None and len(previous):
            raise RuntimeError("an openpi-served policy cannot be guided toward a previous chunk (RTC)")
        start = time.perf_counter()
        chunk, server_ms = self._ask(obs)
        return {"actions": chunk, "timing_ms": {"total": server_ms or (time.perf_counter() - start) * 1e3}}

    def reset(self, seed: int) -> None:
        """Nothing to reseed here: the served policy owns its noise."""

    def close(self) -> None:
        self._ws.close()


OPENPI = "openpi://"


def served_by_openpi(planner) -> bool:
    """Whether a --planner names a policy served by openpi (openpi://host:port)."""
    return str(planner).startswith(OPENPI)
