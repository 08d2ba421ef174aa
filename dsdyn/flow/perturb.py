"""Camera-image perturbations for the robustness study (`eval --perturb`), applied before flow.

Spec strings: `occlusion=0.2` (a grey box over that fraction of the image, placed by the seed and
fixed for the episode), `low-light[=0.35]`, `high-light[=1.8]`, `noise[=12]` (Gaussian, std in grey
levels, fresh each frame), `blink[=0.3]` (the light drops to that factor for 5 of every 10 frames).
Everything is deterministic given (seed, frame index).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsdyn.errors import DsdynError
from dsdyn.registry import lookup

DEFAULTS = {"occlusion": 0.2, "low-light": 0.35, "high-light": 1.8, "noise": 12.0, "blink": 0.3}


@dataclass(frozen=True)
class Perturbation:
    """One perturbation with its strength; `apply(frame, t)` returns a perturbed copy."""

    name: str
    strength: float
    seed: int = 0

    def apply(self, frame: np.ndarray, t: int) -> np.ndarray:
        out = frame.astype(np.float32)
        if self.name == "occlusion":
            h, w = frame.shape[:2]
            rng = np.random.default_rng(self.seed)
            side = np.sqrt(self.strength)
            bh, bw = max(1, round(h * side)), max(1, round(w * side))
            y, x = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
            out[y : y + bh, x : x + bw] = 128.0
        elif self.name in ("low-light", "high-light"):
            out *= self.strength
        elif self.name == "noise":
            rng = np.random.default_rng([self.seed, t])
            out += rng.normal(0.0, self.strength, size=out.shape)
        elif self.name == "blink":
            if (t // 5) % 2:
                out *= self.strength
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def parse_perturbation(spec: str, seed: int = 0) -> Perturbation:
    """`name` or `name=strength` -> Perturbation (unknown names list the valid ones)."""
    name, _, value = spec.partition("=")
    default = lookup(DEFAULTS, name.strip(), "perturbation")
    try:
        strength = float(value) if value else default
    except ValueError as exc:
        raise DsdynError(f"perturbation strength must be a number: {spec!r}") from exc
    if name == "occlusion" and not 0 < strength < 1:
        raise DsdynError(f"occlusion takes a fraction of the image in (0, 1), not {strength}")
    return Perturbation(name.strip(), strength, seed)
