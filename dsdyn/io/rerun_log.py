"""Rerun recordings of rollouts (eval and deploy): images and scalar series per control step, and the
3D scene: every MuJoCo geom drawn once under its body, each body's pose per step, and the TCP path
the queued actions will drive (`log_scene`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = 2, 3, 4, 5, 6  # mujoco.mjtGeom (planes, meshes: not drawn)


def _xyzw(wxyz: np.ndarray) -> list[float]:
    w, x, y, z = (float(v) for v in wxyz)
    return [x, y, z, w]


def _shape(rr, kind: int, size: np.ndarray, colour: list):
    """The Rerun archetype of a MuJoCo geom in its own frame (MuJoCo's capsules and cylinders are
    centred on it, along z, of half-length size[1]; Rerun's capsules start at the origin)."""
    if kind in (SPHERE, ELLIPSOID):
        half = [size[0]] * 3 if kind == SPHERE else size[:3]
        return rr.Ellipsoids3D(half_sizes=[half], colors=colour, fill_mode="solid")
    if kind == CAPSULE:
        return rr.Capsules3D(
            lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]], colors=colour
        )
    if kind == CYLINDER:
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=colour, fill_mode="solid")
    return rr.Boxes3D(half_sizes=[size[:3]], colors=colour, fill_mode="solid")


class RerunRecorder:
    """A `.rrd` file written headless with rerun-sdk; `log` one control step at a time."""

    def __init__(self, path: Path, app: str = "dsdyn"):
        import rerun as rr

        self.rr, self.path = rr, Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(app)
        self.rec.save(str(self.path))
        self._bodies: list[tuple[int, str]] | None = None

    def log(self, step: int, images: dict[str, np.ndarray], scalars: dict[str, np.ndarray]) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=step)
        for name, image in images.items():
            rec.log(name, rr.Image(image))
        for name, values in scalars.items():
            rec.log(name, rr.Scalars(np.atleast_1d(np.asarray(values, float))))

    def log_scene(self, step: int, model, data, tcp_path: np.ndarray | None = None) -> None:
        """The MuJoCo scene at control step `step`: each moving body's pose (`scene/<body>`, its geoms
        drawn once beneath it) and `tcp_path` (n, 3), where the queued actions take the TCP, as a line."""
        rr, rec = self.rr, self.rec
        if self._bodies is None:
            self._bodies = self._log_geometry(model)
        rec.set_time("step", sequence=step)
        for body, name in self._bodies:
            rec.log(
                f"scene/{name}",
                rr.Transform3D(
                    translation=data.xpos[body], quaternion=rr.Quaternion(xyzw=_xyzw(data.xquat[body]))
                ),
            )
        if tcp_path is not None and len(tcp_path) > 1:
            rec.log("scene/plan", rr.LineStrips3D([tcp_path], colors=[(255, 200, 40)], radii=0.004))

    def _log_geometry(self, model) -> list[tuple[int, str]]:
        """Every drawable geom under `scene/<body>/geom_<id>` (static); the bodies that carry one."""
        import mujoco

        rr, rec = self.rr, self.rec
        rec.log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        bodies = set()
        for g in range(model.ngeom):
            kind, size, rgba = int(model.geom_type[g]), model.geom_size[g], model.geom_rgba[g]
            if rgba[3] == 0 or kind not in (SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX):
                continue
            body = int(model.geom_bodyid[g])
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) if body else "world"
            entity = f"scene/{name or f'body_{body}'}/geom_{g}"
            colour = [(np.clip(rgba, 0, 1) * 255).astype(np.uint8)]
            shape = _shape(rr, kind, size, colour)
            pose = rr.Transform3D(
                translation=model.geom_pos[g], quaternion=rr.Quaternion(xyzw=_xyzw(model.geom_quat[g]))
            )
            rec.log(entity, pose, shape, static=True)
            if body:
                bodies.add((body, name or f"body_{body}"))
        return sorted(bodies)

    def finish(self, success: bool) -> None:
        self.rec.log("success", self.rr.Scalars([float(success)]))
        self.rec.flush()
