"""Ground-truth optical flow from the simulator, to measure flow backends against.

For a frame at time a, every pixel's surface point is recovered from the rendered depth and the
geom it shows (segmentation render). Moved rigidly with its body from the pose at a to the pose at b
and projected through the camera at b (which moves too, for the wrist camera), it lands where the
true flow says. Occlusion at b is not modelled; pixels showing nothing are marked invalid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from dsdyn.dynbench.render import make_renderer


@dataclass
class Snapshot:
    """What one camera saw at one instant, with the poses needed to move its pixels."""

    depth: np.ndarray
    """(H, W) distance along the optical axis (m)."""
    geom: np.ndarray
    """(H, W) geom id shown at each pixel, -1 for none."""
    body_pos: np.ndarray
    body_mat: np.ndarray
    cam_pos: np.ndarray
    cam_mat: np.ndarray


class FlowTruth:
    """Takes snapshots of a camera and computes the true flow between two of them."""

    def __init__(self, model: mujoco.MjModel, camera: str, size: int, scene_option: mujoco.MjvOption):
        self.model, self.camera, self.size = model, camera, size
        self.cam_id = model.camera(camera).id
        self.focal = (size / 2) / math.tan(math.radians(model.cam_fovy[self.cam_id]) / 2)
        self.option = scene_option
        self._depth = make_renderer(model, size, size)
        self._depth.enable_depth_rendering()
        self._seg = make_renderer(model, size, size)
        self._seg.enable_segmentation_rendering()
        v, u = np.mgrid[0:size, 0:size].astype(np.float64)
        self._u, self._v = u + 0.5, v + 0.5  # pixel centres

    def snapshot(self, data: mujoco.MjData) -> Snapshot:
        for r in (self._depth, self._seg):
            r.update_scene(data, camera=self.camera, scene_option=self.option)
        depth = self._depth.render().astype(np.float64)
        seg = self._seg.render()
        geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
        return Snapshot(
            depth,
            geom,
            data.xpos.copy(),
            data.xmat.reshape(-1, 3, 3).copy(),
            data.cam_xpos[self.cam_id].copy(),
            data.cam_xmat[self.cam_id].reshape(3, 3).copy(),
        )

    def unproject(self, snap: Snapshot) -> np.ndarray:
        """(H, W, 3) world point of every pixel."""
        half = self.size / 2
        x = (self._u - half) / self.focal * snap.depth
        y = -(self._v - half) / self.focal * snap.depth
        cam = np.stack([x, y, -snap.depth], axis=-1)  # MuJoCo cameras look along -z, y up
        return cam @ snap.cam_mat.T + snap.cam_pos

    def project(self, points: np.ndarray, snap: Snapshot) -> np.ndarray:
        """(..., 2) pixel coordinates (x right, y down) of world points seen by the camera at `snap`."""
        cam = (points - snap.cam_pos) @ snap.cam_mat
        z = -cam[..., 2]
        half = self.size / 2
        return np.stack([half + self.focal * cam[..., 0] / z, half - self.focal * cam[..., 1] / z], axis=-1)

    def flow(self, a: Snapshot, b: Snapshot) -> tuple[np.ndarray, np.ndarray]:
        """True (H, W, 2) flow from a to b on a's pixel grid, and the (H, W) mask of valid pixels."""
        valid = a.geom >= 0
        body = np.where(valid, self.model.geom_bodyid[np.maximum(a.geom, 0)], 0)
        world = self.unproject(a)
        local = np.einsum("hwji,hwj->hwi", a.body_mat[body], world - a.body_pos[body])
        moved = np.einsum("hwij,hwj->hwi", b.body_mat[body], local) + b.body_pos[body]
        target = self.project(moved, b)
        flow = target - np.stack([self._u, self._v], axis=-1)
        return flow.astype(np.float32), valid

    def close(self) -> None:
        self._depth.close()
        self._seg.close()


def flow_errors(estimate: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """End-point error (px) and angular error (degrees, Baker et al.) over the masked pixels."""
    if not mask.any():
        return {"epe": float("nan"), "angular_deg": float("nan"), "pixels": 0}
    e, g = estimate[mask].astype(np.float64), truth[mask].astype(np.float64)
    epe = np.linalg.norm(e - g, axis=-1)
    dot = (e * g).sum(-1) + 1.0
    norms = np.sqrt(((e * e).sum(-1) + 1.0) * ((g * g).sum(-1) + 1.0))
    angle = np.degrees(np.arccos(np.clip(dot / norms, -1.0, 1.0)))
    return {"epe": float(epe.mean()), "angular_deg": float(angle.mean()), "pixels": int(mask.sum())}
