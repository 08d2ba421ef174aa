"""Where the tracked bodies are in the front camera's image: pixel labels that teach the estimate
head's front-camera keypoints to sit on the objects.

The front camera is fixed in the scene, so a body's position (privileged state, known in every
demonstration) projects to one pixel. Each task's first `PER_TASK` tracked bodies get a keypoint of
their own (`SLOTS`): keypoint `SLOTS[task][j]` of the front encoder is trained to be where body j of
that task is (a slot per task and body, because one local detector cannot know that the red cube is
body 0 in one task and body 1 in another). Regressing the object state alone left the keypoints to
find the 2-5 px objects through an MLP's gradient; with this the image position is learnt directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import mujoco
import numpy as np

from dsdyn.dynbench import scene
from dsdyn.dynbench.tasks import TASKS
from dsdyn.models.planner import PROPRIO_DIM

PER_TASK = 2
"""Tracked bodies located per task (the moving target is always among them; mobile_pour's balls,
identical to one another, are not)."""


def _slots() -> dict[str, tuple[int, ...]]:
    slots, n = {}, 0
    for name, task in TASKS.items():
        k = min(PER_TASK, len(task.tracked))
        slots[name] = tuple(range(n, n + k))
        n += k
    return slots


SLOTS: dict[str, tuple[int, ...]] = _slots()
"""Per task, the front keypoint of each of its first tracked bodies."""
N_SLOTS = sum(len(s) for s in SLOTS.values())


@dataclass(frozen=True)
class Camera:
    """A fixed pinhole camera as MuJoCo places it (looking along its -z, y up)."""

    pos: np.ndarray  # (3,) world position
    mat: np.ndarray  # (3, 3) columns: the camera's x, y, z axes in the world
    fovy: float  # vertical field of view, degrees

    def project(self, points: np.ndarray, size: int) -> np.ndarray:
        """(..., 3) world points -> (..., 2) pixel coordinates (x right, y down; pixel i spans
        [i, i + 1)) in a size x size image."""
        cam = (points - self.pos) @ self.mat
        depth = np.maximum(-cam[..., 2], 1e-6)
        focal = (size / 2) / math.tan(math.radians(self.fovy) / 2)
        return np.stack([size / 2 + focal * cam[..., 0] / depth, size / 2 - focal * cam[..., 1] / depth], -1)


@cache
def front_camera() -> Camera:
    """The scene's front camera (the same in every task)."""
    model = mujoco.MjModel.from_xml_string(scene.world_xml("").replace("{dt}", "0.002"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = model.camera("front").id
    return Camera(
        data.cam_xpos[cam].copy(), data.cam_xmat[cam].reshape(3, 3).copy(), float(model.cam_fovy[cam])
    )


def keypoint_labels(
    objects: np.ndarray, tasks: list[str], size: int, offsets: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Front-camera keypoint targets of a batch.

    objects: (B, OBJECT_DIM) raw object features (`dsdyn.models.inputs.object_features`); tasks: each
    row's task; offsets: (B, 2) the (row, column) pixel shift each front image got from
    `dsdyn.models.augment.shift_images` (or None). Returns labels (B, N_SLOTS, 2), x and y in [-1, 1]
    as the encoders' spatial softmax measures them, and mask (B, N_SLOTS): the task's own slots whose
    body is inside the image.
    """
    b = len(tasks)
    labels = np.zeros((b, N_SLOTS, 2), np.float32)
    mask = np.zeros((b, N_SLOTS), bool)
    tcp = objects[:, PROPRIO_DIM - 3 : PROPRIO_DIM]
    for j in range(PER_TASK):
        rows = np.array([i for i, t in enumerate(tasks) if len(SLOTS[t]) > j], int)
        if len(rows) == 0:
            continue
        start = PROPRIO_DIM + 10 * j
        world = objects[rows, start : start + 3] + tcp[rows]
        pix = front_camera().project(world.astype(np.float64), size)
        if offsets is not None:  # shift_images moved what was at pixel p + offset to p
            pix = pix - offsets[rows][:, ::-1]
        slot = np.array([SLOTS[tasks[i]][j] for i in rows])
        labels[rows, slot] = 2 * pix / size - 1
        mask[rows, slot] = (np.abs(labels[rows, slot]) <= 1).all(-1)
    return labels, mask
