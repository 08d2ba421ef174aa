"""Where the tracked bodies are in the cameras' images: pixel labels that teach the estimate head's
keypoints to sit on the objects.

The front camera is fixed in the scene and the wrist camera rides on the hand (placed by forward
kinematics from the measured joints), so a body's position (privileged state, known in every
demonstration) projects to one pixel in each. Each task's first `PER_TASK` tracked bodies get a keypoint of
their own (`SLOTS`): keypoint `SLOTS[task][j]` of a camera's encoder is trained to be where body j of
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

from dsdyn.dynbench.sim import build_model, robot_model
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
    """Pinhole cameras as MuJoCo places them (looking along their -z, y up): one pose, or one per row."""

    pos: np.ndarray  # (3,) or (B, 3) world position
    mat: np.ndarray  # (3, 3) or (B, 3, 3): columns are the camera's x, y, z axes in the world
    fovy: float  # vertical field of view, degrees

    def project(self, points: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
        """(B, 3) world points -> (B, 2) pixel coordinates (x right, y down; pixel i spans [i, i + 1))
        in a size x size image, and (B,) whether each is in front of the camera."""
        pixels, depth = self.project_depth(points, size)
        return pixels, depth > 0.01

    def project_depth(self, points: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
        """`project`'s pixel coordinates, and (B,) each point's depth along the camera's axis (m)."""
        rel = points - self.pos
        cam = rel @ self.mat if self.mat.ndim == 2 else np.einsum("bi,bij->bj", rel, self.mat)
        depth = -cam[:, 2]
        z = np.maximum(depth, 1e-6)
        f = self.focal(size)
        return np.stack([size / 2 + f * cam[:, 0] / z, size / 2 - f * cam[:, 1] / z], -1), depth

    def focal(self, size: int) -> float:
        """The focal length in pixels of a size x size image."""
        return (size / 2) / math.tan(math.radians(self.fovy) / 2)


@cache
def _scene() -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The scene without a task's objects: the robot (the default Panda) and the cameras."""
    model = build_model("", "", robot_model("panda"))
    return model, mujoco.MjData(model)


def camera_poses(camera: str, qpos: np.ndarray) -> Camera:
    """Where `camera` is for each row of measured joints qpos (B, 7): the front camera is fixed, the
    wrist camera rides on the hand (placed by forward kinematics)."""
    model, data = _scene()
    cam = model.camera(camera).id
    fovy = float(model.cam_fovy[cam])
    adr = np.array([model.jnt_qposadr[model.joint(f"joint{i}").id] for i in range(1, 8)])
    if model.cam_bodyid[cam] == 0:  # on the world body: one pose for every row
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)  # camera poses (mj_kinematics leaves them)
        return Camera(data.cam_xpos[cam].copy(), data.cam_xmat[cam].reshape(3, 3).copy(), fovy)
    pos, mat = np.zeros((len(qpos), 3)), np.zeros((len(qpos), 3, 3))
    for i, q in enumerate(qpos):
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)  # camera poses (mj_kinematics leaves them)
        pos[i], mat[i] = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    return Camera(pos, mat, fovy)


def keypoint_labels(
    objects: np.ndarray,
    tasks: list[str],
    size: int,
    cameras: tuple[str, ...] = ("front",),
    offsets: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Keypoint targets of a batch in each camera.

    objects: (B, OBJECT_DIM) raw object features (`dsdyn.models.inputs.object_features`); tasks: each
    row's task; offsets: (B, len(cameras), 2) the (row, column) pixel shift each image got from
    `dsdyn.models.augment.shift_images` (or None). Returns labels (B, len(cameras), N_SLOTS, 2), x and
    y in [-1, 1] as the encoders' spatial softmax measures them, and mask (B, len(cameras), N_SLOTS):
    the task's own slots whose body is in the camera's view.
    """
    pixels, radii, mask = body_discs(objects, tasks, size, cameras)
    if offsets is not None:  # shift_images moved what was at pixel p + offset to p
        pixels = pixels - offsets[:, :, None, ::-1]
    own = np.zeros((len(tasks), 1, N_SLOTS, 1), bool)
    for i, task in enumerate(tasks):
        own[i, 0, list(SLOTS[task])] = True
    labels = np.where(own, 2 * pixels / size - 1, 0).astype(np.float32)
    return labels, mask & (np.abs(labels) <= 1).all(-1)


def body_discs(
    objects: np.ndarray, tasks: list[str], size: int, cameras: tuple[str, ...] = ("front",)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each row's tracked bodies are in each camera's size x size image, and how large they
    look: pixels (B, len(cameras), N_SLOTS, 2) of their origins (x, y), radii (B, len(cameras),
    N_SLOTS) in pixels (`slot_radii` at the body's depth) and (B, len(cameras), N_SLOTS) which of the
    task's own slots are in front of the camera (`keypoint_labels` adds: and inside the image)."""
    b = len(tasks)
    pixels = np.zeros((b, len(cameras), N_SLOTS, 2), np.float64)
    radii = np.zeros((b, len(cameras), N_SLOTS), np.float64)
    mask = np.zeros((b, len(cameras), N_SLOTS), bool)
    tcp = objects[:, PROPRIO_DIM - 3 : PROPRIO_DIM].astype(np.float64)
    for c, name in enumerate(cameras):
        camera = camera_poses(name, objects[:, :7].astype(np.float64))
        for j in range(PER_TASK):
            rows = np.array([i for i, t in enumerate(tasks) if len(SLOTS[t]) > j], int)
            if len(rows) == 0:
                continue
            start = PROPRIO_DIM + 10 * j
            world = objects[rows, start : start + 3] + tcp[rows]
            pose = camera if camera.pos.ndim == 1 else Camera(camera.pos[rows], camera.mat[rows], camera.fovy)
            pix, depth = pose.project_depth(world, size)
            slot = np.array([SLOTS[tasks[i]][j] for i in rows])
            pixels[rows, c, slot] = pix
            radii[rows, c, slot] = pose.focal(size) * slot_radii()[slot] / np.maximum(depth, 1e-6)
            mask[rows, c, slot] = depth > 0.01
    return pixels, radii, mask


@cache
def slot_radii() -> np.ndarray:
    """(N_SLOTS,) each slot's body's radius (m): how far its geoms (and those of the bodies below
    it) reach from its origin, by their bounding spheres, in the task's scene as built."""
    from dsdyn.dynbench.env import body_geoms

    radii = np.zeros(N_SLOTS)
    for name, task in TASKS.items():
        task = task()
        model = build_model(task.objects_xml(), task.actuators_xml(), robot_model("panda"))
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        for j, slot in enumerate(SLOTS[name]):
            body = task.tracked[j]
            geoms = body_geoms(model, body)
            reach = (
                np.linalg.norm(data.geom_xpos[geoms] - data.body(body).xpos, axis=1)
                + model.geom_rbound[geoms]
            )
            radii[slot] = reach.max()
    return radii


def slot_heights(objects: np.ndarray, tasks: list[str]) -> np.ndarray:
    """(N_SLOTS,) the median world height (m) of each slot's body over frames `objects` (raw object
    features) of tasks `tasks` (0 for a slot whose task is not among them)."""
    heights = np.zeros(N_SLOTS, np.float32)
    tasks_arr = np.asarray(tasks)
    for task, slots in SLOTS.items():
        rows = np.flatnonzero(tasks_arr == task)
        for j, slot in enumerate(slots):
            if len(rows):
                start = PROPRIO_DIM + 10 * j
                heights[slot] = np.median(objects[rows, start + 2] + objects[rows, PROPRIO_DIM - 1])
    return heights


def wrist_in_tcp() -> tuple[np.ndarray, np.ndarray, float]:
    """The wrist camera in the TCP's frame: its position (3,), its axes as columns (3, 3) and fovy."""
    model, data = _scene()
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    cam, tcp = model.camera("wrist").id, model.site("tcp").id
    rot = data.site_xmat[tcp].reshape(3, 3)
    offset = rot.T @ (data.cam_xpos[cam] - data.site_xpos[tcp])
    return offset, rot.T @ data.cam_xmat[cam].reshape(3, 3), float(model.cam_fovy[cam])


def slot_targets(tasks: list[str], bodies: int, slots: int) -> np.ndarray:
    """(B, bodies) int64: the slot of each row's first `bodies` tracked bodies, -1 where its task has
    no slot for that body (or the slot is beyond the planner's first `slots`)."""
    out = np.full((len(tasks), bodies), -1, np.int64)
    for i, task in enumerate(tasks):
        for j, slot in enumerate(SLOTS[task][:bodies]):
            out[i, j] = slot if slot < slots else -1
    return out


def fit_geometry(model, objects: np.ndarray, tasks: list[str], normalizer=None) -> None:
    """Give an estimating planner with `geometric_slots` the front camera and its slots' heights (and,
    with a geometric prior or wrist, the wrist camera on the hand and the object features' statistics
    from `normalizer`)."""
    import torch  # only here: the labels above are numpy

    g = model.cfg.geometric_slots
    if g > N_SLOTS:
        raise ValueError(f"geometric_slots ({g}) cannot exceed the located bodies ({N_SLOTS})")
    cam = camera_poses("front", np.zeros((1, 7)))
    focal = (model.cfg.image_size / 2) / math.tan(math.radians(cam.fovy) / 2)
    like = model.camera_pos
    model.camera_pos.copy_(torch.as_tensor(cam.pos, dtype=like.dtype))
    model.camera_mat.copy_(torch.as_tensor(cam.mat, dtype=like.dtype))
    model.camera_focal.fill_(focal)
    model.slot_height.copy_(torch.as_tensor(slot_heights(objects, tasks)[:g], dtype=like.dtype))
    if model.cfg.geometric_wrist:
        offset, axes, fovy = wrist_in_tcp()
        model.wrist_pos.copy_(torch.as_tensor(offset, dtype=like.dtype))
        model.wrist_mat.copy_(torch.as_tensor(axes, dtype=like.dtype))
        model.wrist_focal.fill_((model.cfg.image_size / 2) / math.tan(math.radians(fovy) / 2))
    if model.cfg.geometric_prior or model.cfg.geometric_wrist:
        if normalizer is None or normalizer.objects_mean is None:
            raise ValueError("a geometric prior or wrist needs the object features' normaliser")
        model.objects_mean.copy_(torch.as_tensor(normalizer.objects_mean, dtype=like.dtype))
        model.objects_std.copy_(torch.as_tensor(normalizer.objects_std, dtype=like.dtype))
