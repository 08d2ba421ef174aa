"""Mean/std normalisation of robot states and actions, computed from the training data."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class Normalizer:
    """Per-dimension statistics; values are mapped to (x - mean) / std."""

    state_mean: np.ndarray
    state_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray

    @classmethod
    def fit(cls, states: np.ndarray, actions: np.ndarray, floor: float = 1e-3) -> Normalizer:
        """Statistics of (N, S) states and (N, A) actions; std is floored so constant dims stay finite."""
        s, a = np.asarray(states, np.float64), np.asarray(actions, np.float64)
        return cls(
            s.mean(0).astype(np.float32),
            np.maximum(s.std(0), floor).astype(np.float32),
            a.mean(0).astype(np.float32),
            np.maximum(a.std(0), floor).astype(np.float32),
        )

    def to_dict(self) -> dict[str, list[float]]:
        return {
            k: getattr(self, k).tolist() for k in ("state_mean", "state_std", "action_mean", "action_std")
        }

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        return cls(
            **{
                k: np.asarray(d[k], np.float32)
                for k in ("state_mean", "state_std", "action_mean", "action_std")
            }
        )

    def state(self, x: torch.Tensor) -> torch.Tensor:
        return (x - _t(self.state_mean, x)) / _t(self.state_std, x)

    def action(self, x: torch.Tensor) -> torch.Tensor:
        return (x - _t(self.action_mean, x)) / _t(self.action_std, x)

    def unaction(self, x: torch.Tensor) -> torch.Tensor:
        return x * _t(self.action_std, x) + _t(self.action_mean, x)


def _t(v: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(v, dtype=like.dtype, device=like.device)
