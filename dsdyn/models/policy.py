"""The planner as a policy: `infer(obs) -> chunk`, the one entry point the runtime, eval, profile and
deploy use; and the refiner as a per-step policy: `residual(obs, planned)`. Neither knows where
observations come from."""

from __future__ import annotations

import contextlib
import copy
import time
from collections.abc import Callable
from contextlib import contextmanager

import cv2
import numpy as np
import torch

from dsdyn.models.inputs import measured_robot, motion_input, observed_objects, rgb_input
from dsdyn.models.normalizer import Normalizer
from dsdyn.models.planner import PROPRIO_DIM, FlowMatching, Guidance, PlannerConfig, rtc_weights
from dsdyn.models.refiner import Refiner
from dsdyn.models.refiner_config import RefinerConfig
from dsdyn.models.tokenizer import tokenize


class PlannerPolicy:
    """Wraps a trained planner (on images or on state) and its normaliser.

    `obs` holds, per camera name, the (H, W, 3) uint8 image; `qtarget` (7) and `gripper_cmd` (1), the
    commanded state (rolled forward by the caller when it wants future-state awareness);
    `instruction`; and, for the motion stream, `flow` {camera: (H, W, 2) pixels per stride} or, for
    the frame-stack variant, `past` {camera: (H, W, 3) image `stride` steps back}; a planner that
    estimates the objects from its images also reads the measured `qpos`, `gripper` and `ee_pos`. A
    planner on state
    reads no images but `qpos`, `gripper`, `ee_pos`, `privileged` and `context` (the environment's
    observation keys; see `dsdyn.models.inputs.object_features`).
    """

    def __init__(
        self,
        model: FlowMatching,
        normalizer: Normalizer,
        device: str = "cpu",
        seed: int = 0,
        warmup: bool = True,
    ):
        self.model = model.to(device).eval()
        self.cfg = model.cfg
        self.normalizer = normalizer
        self.device = torch.device(device)
        self.generator = torch.Generator(device=self.device)
        self._text: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        if warmup:  # the first call pays for lazy initialisation; keep it out of measured latencies
            self.infer(self.blank_obs())
        self.generator.manual_seed(seed)

    def reset(self, seed: int) -> None:
        """Reseed the sampling noise (eval does it per episode, so any worker gives the same episode)."""
        self.generator.manual_seed(seed)

    def with_own_noise(self) -> PlannerPolicy:
        """This policy with a sampling generator of its own, the model and normaliser shared: what each
        of several episodes stepped side by side in one process plans with."""
        twin = copy.copy(self)
        twin.generator = torch.Generator(device=self.device)
        return twin

    def close(self) -> None:
        """Nothing to release (a served policy's client closes its connection here)."""

    def _tokens(self, instruction: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Token ids and mask (1, L) of an instruction; an episode repeats one, so it is kept."""
        if instruction not in self._text:
            ids, mask = tokenize(instruction, self.cfg.vocab_size, self.cfg.max_text)
            self._text[instruction] = (
                torch.as_tensor(ids[None], device=self.device),
                torch.as_tensor(mask[None], device=self.device),
            )
        return self._text[instruction]

    def blank_obs(self) -> dict:
        """An all-zero observation of the right shapes (for warm-up and tests)."""
        return self.blank_obs_of(self.cfg)

    @staticmethod
    def blank_obs_of(cfg: PlannerConfig) -> dict:
        """An all-zero observation of the shapes a planner of config `cfg` takes."""
        size, cams = cfg.image_size, cfg.cameras
        obs = {c: np.zeros((size, size, 3), np.uint8) for c in cams}
        obs.update(
            qtarget=np.zeros(7, np.float32),
            gripper_cmd=np.ones(1, np.float32),
            instruction="",
            flow={c: np.zeros((size, size, 2), np.float32) for c in cams},
            past={c: np.zeros((size, size, 3), np.uint8) for c in cams},
            qpos=np.zeros(7, np.float32),
            gripper=np.ones(1, np.float32),
            ee_pos=np.zeros(3, np.float32),
            privileged=np.zeros(10, np.float32),
            context=np.zeros(0, np.float32),
        )
        return obs

    def check_obs(self, obs: dict) -> dict:
        """`obs` with every input this planner reads present and of the right shape and type (for
        observations from outside the process, e.g. the planner server); ValueError naming the first
        problem otherwise."""
        cfg, size = self.cfg, self.cfg.image_size

        def array(value, shape: tuple[int, ...], name: str, dtype=None) -> np.ndarray:
            arr = np.asarray(value)
            if arr.shape != shape or (dtype is not None and arr.dtype != dtype):
                raise ValueError(
                    f"{name} must be {np.dtype(dtype).name if dtype else 'float'} of shape {shape}, "
                    f"got {arr.dtype} {arr.shape}"
                )
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} has non-finite values")
            return arr

        absent = [c for c in cfg.cameras if c not in obs]
        if absent:
            raise ValueError(
                f"this planner takes camera images ({', '.join(cfg.cameras)}; trained with --inputs images), "
                f"but the observation has no {', '.join(absent)}"
            )
        out = {c: array(obs.get(c), (size, size, 3), c, np.uint8) for c in cfg.cameras}
        out["qtarget"] = array(obs.get("qtarget"), (7,), "qtarget").astype(np.float32)
        out["gripper_cmd"] = array(obs.get("gripper_cmd"), (1,), "gripper_cmd").astype(np.float32)
        if not isinstance(obs.get("instruction"), str):
            raise ValueError("instruction must be a string")
        out["instruction"] = obs["instruction"]
        if "shift" in obs:  # the steps the state was rolled forward through (see PlannerInputs.for_planner)
            shift = array(obs["shift"], (), "shift")
            if shift.dtype.kind not in "iu" or shift < 0:
                raise ValueError(f"shift must be a whole number of steps >= 0, got {shift}")
            out["shift"] = int(shift)
        if cfg.inputs == "state" or cfg.estimates_objects:
            (observed_objects if cfg.inputs == "state" else measured_robot)(obs)  # names what is missing
            for key, shape in (("qpos", (7,)), ("gripper", (1,)), ("ee_pos", (3,))):
                out[key] = array(obs[key], shape, key).astype(np.float32)
        if cfg.inputs == "state":
            for key in ("privileged", "context"):
                out[key] = np.asarray(obs[key], np.float32).reshape(-1)
                array(out[key], out[key].shape, key)
            if len(out["privileged"]) % 10:
                raise ValueError("privileged must hold 10 numbers per tracked body")
        for key, shape, dtype, needed in (
            ("flow", (size, size, 2), None, cfg.uses_flow),
            ("past", (size, size, 3), np.uint8, cfg.uses_past_frame),
        ):
            if needed:
                streams = obs.get(key)
                if not isinstance(streams, dict):
                    raise ValueError(f"this planner needs '{key}': a map camera -> array")
                out[key] = {
                    c: array(streams.get(c), shape, f"{key}.{c}", dtype).astype(dtype or np.float32)
                    for c in cfg.cameras
                }
        return out

    def _guidance(self, previous: np.ndarray, delay: int, execute: int, beta: float) -> Guidance:
        h = self.cfg.horizon
        n = min(len(previous), h)
        target = np.zeros((h, self.cfg.action_dim), np.float32)
        target[:n] = previous[:n]
        weights = rtc_weights(h, delay, execute)
        weights[n:] = 0.0  # no plan to follow beyond the old chunk's end
        normalised = self.normalizer.action(torch.as_tensor(target, device=self.device))[None]
        return Guidance(normalised, weights, beta)

    @contextmanager
    def _clock(self, timing: dict[str, float], name: str):
        start = time.perf_counter()
        yield
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        timing[name] = timing.get(name, 0.0) + (time.perf_counter() - start) * 1e3

    def _estimate(self, features: torch.Tensor, observations: list[dict]) -> torch.Tensor:
        """The perception's object features (B, object_dim), normalised, from the image features of B
        observations and their measured robot state."""
        robot = torch.zeros((len(observations), self.cfg.object_dim), device=self.device)  # normalised below
        measured = np.stack([measured_robot(o) for o in observations])
        robot[:, :PROPRIO_DIM] = torch.as_tensor(measured, device=self.device)
        proprio = self.normalizer.objects(robot)[:, :PROPRIO_DIM]
        return self.model.estimate(features, proprio)

    def estimate_objects(self, obs: dict) -> np.ndarray:
        """(object_dim,) float32: what the perception of a planner with the estimate head reads of the
        objects in this observation (its images, motion stream and measured robot state), in the units of
        `observed_objects`: what a refiner on estimates (`--inputs estimate`) reads in place of the
        simulator's object state, at every step it decides."""
        return self.estimate_objects_batch([obs])[0]

    def read_objects(self, obs: dict, spreads: bool = True) -> dict:
        """`read_objects_batch` of one observation: {"estimate": (object_dim,), "keypoint_spread":
        (cameras, keypoints)}."""
        return {key: values[0] for key, values in self.read_objects_batch([obs], spreads=spreads).items()}

    def estimate_objects_batch(self, observations: list[dict], batch: int = 64) -> np.ndarray:
        """`estimate_objects` of many observations (N, object_dim), `batch` at a time (on a CPU the
        encoders cost about a third as much a frame at batch 64 as at batch 1)."""
        return self.read_objects_batch(observations, batch, spreads=False)["estimate"]

    @torch.no_grad()
    def read_objects_batch(self, observations: list[dict], batch: int = 64, spreads: bool = True) -> dict:
        """What the perception reads of many observations: {"estimate": (N, object_dim)
        (`estimate_objects_batch`), and with `spreads` "keypoint_spread": (N, cameras, keypoints), how
        far in pixels each camera's E_rgb keypoint is spread (`SpatialSoftmax.features_and_spread`: wide
        where what it locates is out of sight)}."""
        if not self.cfg.estimates_objects:
            raise ValueError("this planner does not estimate the objects (train it with --head estimate)")
        out, spread = [], [] if spreads else None
        one = small_batch_convolutions(self.device) if len(observations) == 1 else contextlib.nullcontext()
        with one:
            for i in range(0, len(observations), batch):
                part = observations[i : i + batch]
                estimate = self._estimate(self._image_features(part, {}, spread), part)
                out.append(self.normalizer.unobjects(estimate).cpu().numpy().astype(np.float32))
        reading = {"estimate": np.concatenate(out)}
        if spread is not None:
            reading["keypoint_spread"] = torch.cat(spread).cpu().numpy().astype(np.float32)
        return reading

    def _image_features(
        self, observations: list[dict], timing: dict, spreads: list[torch.Tensor] | None = None
    ) -> torch.Tensor:
        """The image encoders' output (B, F) for B observations: E_rgb of every camera, then E_motion;
        with a list `spreads`, the E_rgb keypoints' spreads (B, cameras, K) appended to it."""
        cfg, dev = self.cfg, self.device

        def stacked(get) -> torch.Tensor:  # (B, cameras, ...): one input of every observation
            frames = [np.stack([get(o, c) for c in cfg.cameras]) for o in observations]
            return torch.as_tensor(np.stack(frames), device=dev)

        with self._clock(timing, "preprocess"):
            images = stacked(lambda o, c: o[c])
            flow = stacked(lambda o, c: o["flow"][c]) if cfg.uses_flow else None
            past = stacked(lambda o, c: o["past"][c]) if cfg.uses_past_frame else None
        with self._clock(timing, "flow_image"):
            motion = motion_input(cfg.variant, cfg.flow_max_speed, flow=flow, past=past)
        with self._clock(timing, "rgb_encoder"):
            if spreads is None:
                rgb_tokens = self.model.encode_rgb(rgb_input(images))
            else:
                rgb_tokens, spread = self.model.encode_rgb_spread(rgb_input(images))
                spreads.append(spread)
        with self._clock(timing, "flow_encoder"):
            return self.model.join_tokens(rgb_tokens, self.model.encode_motion(motion))

    @torch.no_grad()
    def infer(
        self,
        obs: dict,
        previous: np.ndarray | None = None,
        delay: int = 0,
        execute: int = 1,
        beta: float = 5.0,
    ) -> dict:
        """{'actions': (H, 8) float32 in env units, 'timing_ms': per part}.

        With `previous` (the rest of the current plan, aligned with the new chunk's steps), sampling
        is guided toward it with Real-Time Chunking's mask for `delay` and execution horizon
        `execute`, and the first `delay` actions are set to it (they run while this chunk computes).
        For the estimate head, `obs["estimate"]`, when there, is taken as the perception's reading of this
        very observation (`estimate_objects`, e.g. batched over a recorded episode) instead of reading
        its images again.
        """
        cfg, dev, timing = self.cfg, self.device, {}
        total = time.perf_counter()
        with self._clock(timing, "preprocess"):
            state = np.concatenate([obs["qtarget"], obs["gripper_cmd"]]).astype(np.float32)
            state = self.normalizer.state(torch.as_tensor(state, device=dev)[None])
            ids, mask = self._tokens(obs["instruction"])
            # The steps the state was rolled forward through, for a planner told its time shift.
            shift = (torch.tensor([float(obs.get("shift", 0))], device=dev),) if cfg.shift_input else ()
        if cfg.inputs == "state":
            with self._clock(timing, "prefix"):
                objects = torch.as_tensor(observed_objects(obs), device=dev)[None]
                prefix, pad = self.model.encode_prefix(
                    self.normalizer.objects(objects), state, ids, mask, *shift
                )
        elif cfg.estimates_objects and "estimate" in obs:  # the perception already read this frame
            with self._clock(timing, "prefix"):
                estimate = torch.as_tensor(np.asarray(obs["estimate"], np.float32), device=dev)[None]
                features = self.normalizer.objects(estimate)
                prefix, pad = self.model.encode_prefix(features, state, ids, mask, *shift)
        else:
            features = self._image_features([obs], timing)
            with self._clock(timing, "prefix"):
                if cfg.estimates_objects:  # features -> the objects' state, then the state planner
                    features = self._estimate(features, [obs])
                prefix, pad = self.model.encode_prefix(features, state, ids, mask, *shift)
        noise = torch.randn((1, cfg.horizon, cfg.action_dim), generator=self.generator, device=dev)
        steps: list[float] = []
        last = [time.perf_counter()]

        def lap(_):
            now = time.perf_counter()
            steps.append((now - last[0]) * 1e3)
            last[0] = now

        guide = (
            self._guidance(previous, delay, execute, beta) if previous is not None and len(previous) else None
        )
        with self._clock(timing, "decode"):
            chunk = self.model.sample(prefix, pad, noise, step_hook=lap, guide=guide)
            actions = self.normalizer.unaction(chunk)[0].cpu().numpy().astype(np.float32)
        if guide is not None:
            frozen = min(delay, len(previous))
            actions[:frozen] = previous[:frozen]
        timing["euler_step_mean"] = float(np.mean(steps))
        timing["total"] = (time.perf_counter() - total) * 1e3
        if not np.all(np.isfinite(actions)):
            raise FloatingPointError(
                "the planner produced non-finite actions; the checkpoint may be corrupted"
            )
        return {"actions": actions, "timing_ms": timing}


@contextmanager
def small_batch_convolutions(device: torch.device):
    """At batch 1 on a CPU, oneDNN's convolutions cost more than they save (the refiner's step: 3.5
    vs 2.3 ms); turn it off for the block. (`torch.backends.mkldnn.flags` would also reset TF32
    settings and warn on every call.)"""
    before = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = device.type != "cpu" and before
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = before


def refiner_inputs(obs: dict, cfg: RefinerConfig) -> tuple[np.ndarray, np.ndarray]:
    """What the refiner sees of an observation: camera images area-resized to its input size
    (n, S, S, 3) uint8, and proprioception [qpos, qtarget, gripper, gripper_cmd] (16) float32; on
    state no images (0, S, S, 3) and the object features after the proprioception; on estimates the
    planner's estimate of them (`obs["estimate"]`, see `RefinerPolicy.inputs`)."""
    size = cfg.image_size
    images = (
        np.stack(
            [
                obs[c]
                if obs[c].shape[0] == size
                else cv2.resize(obs[c], (size, size), interpolation=cv2.INTER_AREA)
                for c in cfg.cameras
            ]
        )
        if cfg.cameras
        else np.zeros((0, size, size, 3), np.uint8)
    )
    parts = [obs["qpos"], obs["qtarget"], obs["gripper"], obs["gripper_cmd"]]
    if cfg.inputs == "state":
        parts.append(observed_objects(obs))
    elif cfg.inputs == "estimate":
        if "estimate" not in obs:
            raise ValueError("a refiner on estimates needs the planner's object estimate ('estimate')")
        parts.append(obs["estimate"])
    return images, np.concatenate(parts).astype(np.float32)


class RefinerPolicy:
    """A Res-Refiner as a per-step policy: `residual(obs, planned) -> (A,)` in env units, which the
    runtime adds to the planned action. Deterministic (the tanh of the Gaussian's mean) unless given a
    generator, as train-refiner does to explore: sampling the Gaussian, or with `noise` the mean plus
    Gaussian noise of that std, drawn anew every `hold` steps (held noise moves the arm somewhere a
    step's noise averages away); `last` keeps what it saw and chose (a replay row: images, state,
    planned action, u). `reset` starts an episode (PlannerAgent.reset calls it): the next call decides
    and the held noise is drawn anew. A refiner on estimates (`inputs="estimate"`) needs `perception`,
    the frozen planner's `PlannerPolicy.estimate_objects`, run on each observation it decides on."""

    def __init__(
        self,
        model: Refiner,
        device: str = "cpu",
        generator: torch.Generator | None = None,
        noise: float | None = None,
        hold: int = 1,
        perception: Callable[[dict], np.ndarray] | None = None,
    ):
        self.model = model.to(device).eval()
        self.cfg = model.cfg
        if self.cfg.inputs == "estimate" and perception is None:
            raise ValueError("a refiner on estimates needs its planner's perception (estimate_objects)")
        self.device = torch.device(device)
        self.generator, self.noise, self.hold = generator, noise, hold
        self.perception = perception
        self.decided = False
        """Whether the last call took a new decision (every `cfg.act_every` calls)."""
        self.reset()

    def reset(self) -> None:
        """Start an episode: the next call decides, exploration noise is drawn anew."""
        self._drawn: torch.Tensor | None = None
        self._steps = 0
        self._calls = 0
        self._held = np.zeros(self.cfg.action_dim, np.float32)
        self.last: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    @torch.no_grad()
    def residual(self, obs: dict, planned: np.ndarray) -> np.ndarray:
        """This step's residual: a new decision every `act_every` calls, the last one held between."""
        self.decided = self._decides_next
        self._calls += 1
        if not self.decided:
            return self._held
        images, state = self.inputs(obs)
        planned = np.asarray(planned, np.float32)
        dev = self.device
        with small_batch_convolutions(dev):
            residual, u = self.model.act(
                torch.as_tensor(images[None], device=dev),
                torch.as_tensor(state[None], device=dev),
                torch.as_tensor(planned[None], device=dev),
                self.generator,
                self._exploration(),
            )
        residual = residual[0].cpu().numpy()
        if not np.all(np.isfinite(residual)):
            raise FloatingPointError(
                "the refiner produced a non-finite residual; the checkpoint may be corrupted"
            )
        self.last = (images, state, planned, u[0].cpu().numpy())
        self._held = residual
        return residual

    def __call__(self, obs: dict, planned: np.ndarray) -> np.ndarray:
        return self.residual(obs, planned)

    def with_own_episode(self) -> RefinerPolicy:
        """This refiner with an episode's state of its own (decision count, held residual, noise), the
        model shared: what each of several episodes stepped side by side in one process refines with."""
        twin = copy.copy(self)
        twin.reset()
        return twin

    @property
    def _decides_next(self) -> bool:
        """Whether the next call takes a new decision (every `cfg.act_every` calls)."""
        return self._calls % self.cfg.act_every == 0

    @property
    def reads_estimate_next(self) -> bool:
        """Whether the next call decides on the perception's estimate (a refiner on estimates, at a
        decision step): `PlannerAgent` then reads it once for the refiner and the planner."""
        return self.cfg.inputs == "estimate" and self._decides_next

    def inputs(self, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        """`refiner_inputs` of an observation, with the perception's estimate for a refiner on estimates
        (`obs["estimate"]` where the caller has read it already)."""
        if self.perception is not None and self.cfg.inputs == "estimate" and "estimate" not in obs:
            obs = dict(obs, estimate=self.perception(obs))
        return refiner_inputs(obs, self.cfg)

    def _exploration(self) -> torch.Tensor | None:
        """This step's exploration noise (1, A), or None to sample the Gaussian (or act by its mode)."""
        if self.noise is None or self.generator is None:
            return None
        if self._drawn is None or self._steps % self.hold == 0:
            shape = (1, self.cfg.action_dim)
            self._drawn = self.noise * torch.randn(shape, generator=self.generator, device=self.device)
        self._steps += 1
        return self._drawn
