"""Dense optical-flow backends (OpenCV), looked up by name.

Convention everywhere in dsdyn: `flow(prev, next)[y, x] = (dx, dy)` in pixels, defined on the
pixel grid of `prev`, so that prev[y, x] is seen at next[y + dy, x + dx]. x grows to the right and y
downward, as in the image. Flow at step t is computed between frames t - stride and t.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from dsdyn.errors import DsdynError
from dsdyn.registry import lookup

QUALITIES = ("ultrafast", "fast", "medium")


@dataclass(frozen=True)
class FlowSpec:
    """Which flow to compute; stored with every flow dataset and planner checkpoint."""

    method: str = "dis"
    """'dis' (OpenCV DIS) or 'farneback'."""
    quality: str = "ultrafast"
    """DIS preset: ultrafast, fast or medium (Farneback ignores it). At 64x64 and stride 4, ultrafast
    is both the fastest and within 8% of the most accurate (benchmarks/results/flow_accuracy.json)."""
    stride: int = 4
    """Frames between the two images compared (flow over t - stride .. t)."""
    max_speed: float = 4.0
    """Flow magnitude (pixels per stride) that maps to full brightness in the polar image."""

    def __post_init__(self):
        if self.stride < 1:
            raise DsdynError(f"flow stride must be at least 1, not {self.stride}")
        if self.quality not in QUALITIES:
            raise DsdynError(f"unknown flow quality '{self.quality}'. Valid: {', '.join(QUALITIES)}")
        if not self.max_speed > 0:
            raise DsdynError(f"max_speed must be positive, not {self.max_speed}")
        lookup(FLOW_METHODS, self.method, "flow method")

    @property
    def label(self) -> str:
        """Short name: 'dis-ultrafast', 'farneback' (which has no quality presets)."""
        return f"dis-{self.quality}" if self.method == "dis" else self.method


class FlowBackend:
    """Computes dense flow between two RGB frames; keeps its OpenCV state between calls."""

    def __init__(self, spec: FlowSpec, compute: Callable[[np.ndarray, np.ndarray], np.ndarray]):
        self.spec = spec
        self._compute = compute

    def gray(self, rgb: np.ndarray) -> np.ndarray:
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)

    def flow_gray(self, prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        """(H, W, 2) float32 flow between two uint8 grayscale images."""
        return self._compute(prev, nxt)

    def __call__(self, prev_rgb: np.ndarray, next_rgb: np.ndarray) -> np.ndarray:
        """(H, W, 2) float32 flow between two (H, W, 3) uint8 RGB frames."""
        return self._compute(self.gray(prev_rgb), self.gray(next_rgb))

    def sequence(self, frames: np.ndarray) -> np.ndarray:
        """(T, H, W, 2) flow of a (T, H, W, 3) clip at this spec's stride; zero for t < stride."""
        k = self.spec.stride
        grays = [self.gray(f) for f in frames]
        out = np.zeros((*frames.shape[:3], 2), np.float32)
        for t in range(k, len(frames)):
            out[t] = self._compute(grays[t - k], grays[t])
        return out


def _dis(spec: FlowSpec) -> FlowBackend:
    preset = {
        "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
        "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
        "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
    }[spec.quality]
    dis = cv2.DISOpticalFlow_create(preset)
    return FlowBackend(spec, lambda prev, nxt: dis.calc(prev, nxt, None))


def _farneback(spec: FlowSpec) -> FlowBackend:
    def compute(prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        return cv2.calcOpticalFlowFarneback(prev, nxt, None, 0.5, 3, 9, 3, 5, 1.1, 0)

    return FlowBackend(spec, compute)


FLOW_METHODS: dict[str, Callable[[FlowSpec], FlowBackend]] = {"dis": _dis, "farneback": _farneback}


def make_flow(spec: FlowSpec) -> FlowBackend:
    """The backend for a spec (raises UnknownName listing the methods)."""
    return lookup(FLOW_METHODS, spec.method, "flow method")(spec)
