"""The refiner's replay buffer: observations stored once, as rows in episode order.

Row i holds an observation (images at the refiner's size, proprioception, the planner's action for
that step) and, once the step is taken, the refiner's action u, the reward and the done flag. Row i
then starts a transition whose next observation is row i + 1 (`valid[i]`). An episode's last row (its
final observation) starts none. Storing each observation once halves the memory of (s, s') pairs.
A row may carry an expert's label for u (`label`, NaN where there is none): the demonstrations'
residual labels, or the scripted expert's residual on a state the refiner itself visited.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import atomic_path

FIELDS = ("images", "state", "planned", "u", "reward", "done", "valid", "label")


class ReplayBuffer:
    """Fixed-capacity buffer of rows (see the module docstring)."""

    def __init__(self, capacity: int, image_shape: tuple[int, ...], state_dim: int, action_dim: int):
        self.capacity = capacity
        self.images = np.zeros((capacity, *image_shape), np.uint8)
        self.state = np.zeros((capacity, state_dim), np.float32)
        self.planned = np.zeros((capacity, action_dim), np.float32)
        self.u = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.valid = np.zeros(capacity, bool)
        self.label = np.full((capacity, action_dim), np.nan, np.float32)
        self.size = 0
        self._open = False  # whether the last row awaits its step

    @property
    def shapes(self) -> tuple[tuple[int, ...], int, int]:
        """(image_shape, state_dim, action_dim): what another buffer of these rows is made with."""
        return self.images.shape[1:], self.state.shape[1], self.planned.shape[1]

    def __len__(self) -> int:
        """Number of transitions."""
        return int(self.valid[: self.size].sum())

    def _append(self, images: np.ndarray, state: np.ndarray, planned: np.ndarray) -> None:
        if self.size >= self.capacity:
            raise DsdynError(f"replay buffer full ({self.capacity} rows)")
        i = self.size
        self.images[i], self.state[i], self.planned[i] = images, state, planned
        self.valid[i] = False
        self.size += 1

    def start(self, images: np.ndarray, state: np.ndarray, planned: np.ndarray) -> None:
        """The first observation of an episode."""
        self._append(images, state, planned)
        self._open = True

    def step(
        self,
        u: np.ndarray,
        reward: float,
        done: bool,
        next_images: np.ndarray,
        next_state: np.ndarray,
        next_planned: np.ndarray,
        label: np.ndarray | None = None,
    ) -> None:
        """The action taken from the last observation (and an expert's label for it, if any), its
        outcome and the next observation."""
        if not self._open:
            raise RuntimeError("step() before start()")
        i = self.size - 1
        self.u[i], self.reward[i], self.done[i], self.valid[i] = u, reward, float(done), True
        if label is not None:
            self.label[i] = label
        self._append(next_images, next_state, next_planned)

    def extend(self, other: ReplayBuffer) -> None:
        """Append `other`'s rows (closed episodes: an episode stepped beside others, kept apart until
        it ended so that this buffer's rows stay in episode order)."""
        n = other.size
        if self.size + n > self.capacity:
            raise DsdynError(f"replay buffer full ({self.capacity} rows)")
        for k in FIELDS:
            getattr(self, k)[self.size : self.size + n] = getattr(other, k)[:n]
        self.size += n
        self._open = False

    def label_episode(self, first: int) -> None:
        """Label each transition of the episode whose first row is `first` (the latest) with the u it
        took: filtered BC's labels, once the episode is known to have succeeded."""
        rows = slice(first, self.size - 1)  # the last row is the final observation: no transition
        self.label[rows] = self.u[rows]

    def sample(
        self, rng: np.random.Generator, n: int, n_step: int = 1, discount: float = 1.0
    ) -> dict[str, np.ndarray]:
        """n transitions drawn uniformly, each of up to `n_step` steps: obs fields from its first row;
        `reward` the discounted sum of the rewards on the way; next_* from the row it ends at (n_step
        later, or earlier where the episode ends); `discount` the factor on that row's value,
        discount ** steps, 0 where the episode terminated on the way."""
        starts = np.flatnonzero(self.valid[: self.size])
        if len(starts) == 0:
            raise DsdynError("the replay buffer holds no transitions yet")
        i = rng.choice(starts, n, replace=True)
        reward = np.zeros(n, np.float32)
        factor = np.ones(n, np.float32)
        end = i.copy()
        going = np.ones(n, bool)  # still inside the episode, not yet terminated
        for _ in range(n_step):
            reward += going * factor * self.reward[end]
            factor = np.where(going, factor * discount, factor)
            going &= self.done[end] == 0
            end = np.where(going | (self.done[end] > 0), end + 1, end)  # a terminal step ends at its row
            going &= self.valid[end]  # the row reached starts no transition: the episode ended there
        factor = np.where(self.done[end - 1] > 0, 0.0, factor).astype(np.float32)
        return {
            "images": self.images[i],
            "state": self.state[i],
            "planned": self.planned[i],
            "u": self.u[i],
            "label": self.label[i],
            "reward": reward,
            "discount": factor,
            "next_images": self.images[end],
            "next_state": self.state[end],
            "next_planned": self.planned[end],
        }

    def save(self, path: Path) -> None:
        """The used rows, atomically (uncompressed .npz: images barely compress and speed matters)."""
        with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
            np.savez(f, **{k: getattr(self, k)[: self.size] for k in FIELDS})

    def load(self, path: Path) -> None:
        try:
            with np.load(path) as data:
                n = len(data["valid"])
                if n > self.capacity:
                    raise DsdynError(f"{path}: {n} rows do not fit a buffer of {self.capacity}")
                for k in FIELDS:
                    getattr(self, k)[:n] = data[k]
        except (OSError, KeyError, ValueError) as exc:
            raise DsdynError(
                f"{path}: unreadable replay buffer ({exc}); use --overwrite to start again"
            ) from exc
        self.size, self._open = n, False


def sample_mixed(
    offline: ReplayBuffer,
    online: ReplayBuffer | None,
    rng: np.random.Generator,
    n: int,
    offline_ratio: float,
    n_step: int = 1,
    discount: float = 1.0,
) -> dict[str, np.ndarray]:
    """RLPD's symmetric sampling: round(n * offline_ratio) transitions from the demonstrations, the
    rest from online experience (all offline while there is none yet); `offline` marks the first.
    Transitions of `n_step` steps (see `ReplayBuffer.sample`)."""
    n_off = n if online is None or len(online) == 0 else round(n * offline_ratio)
    parts = [
        buf.sample(rng, k, n_step, discount) for buf, k in ((offline, n_off), (online, n - n_off)) if k > 0
    ]
    batch = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    batch["offline"] = np.arange(n) < n_off
    return batch
