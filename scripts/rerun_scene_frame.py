"""One control step of a recording's 3D scene, drawn from the .rrd itself (for docs, and to look at a
scene without the Rerun viewer): each geom's centre where its body's pose puts it, sized and coloured
as recorded, and the TCP's planned path.

    python scripts/rerun_scene_frame.py RECORDING.rrd OUT.png [--step N (default: the middle)]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import rerun.chunk


def _rotate(xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    x, y, z, w = xyzw
    u = np.array([x, y, z])
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--step", type=int, default=None)
    args = parser.parse_args()

    poses: dict[str, dict[int, tuple]] = {}  # entity -> step -> (translation, quaternion)
    geoms: dict[str, dict] = {}  # geom entity -> its static pose, size and colour
    plan: dict[int, np.ndarray] = {}
    for chunk in rerun.chunk.RrdReader(args.recording).stream():
        path, batch = chunk.entity_path, chunk.to_record_batch()
        cols = {n: batch.column(n).to_pylist() for n in batch.schema.names if n != "log_time"}
        if "/geom_" in path:
            entry = geoms.setdefault(path, {})
            for key in cols:
                if key.split(":")[-1] in (
                    "translation",
                    "quaternion",
                    "half_sizes",
                    "radii",
                    "lengths",
                    "colors",
                ):
                    entry[key] = cols[key][0]
        elif path.startswith("/scene/") and "Transform3D:translation" in cols and "step" in cols:
            for s, t, q in zip(cols["step"], cols["Transform3D:translation"], cols["Transform3D:quaternion"]):
                poses.setdefault(path, {})[s] = (np.array(t[0]), np.array(q[0]))
        elif path == "/scene/plan":
            for s, strips in zip(cols["step"], cols["LineStrips3D:strips"]):
                plan[s] = np.array(strips[0])
    steps = sorted(plan) or sorted(next(iter(poses.values())))
    step = args.step if args.step is not None else steps[len(steps) // 2]

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for path, g in geoms.items():
        body = path.rsplit("/geom_", 1)[0]
        centre = np.array(g.get("Transform3D:translation", [[0, 0, 0]])[0], float)
        if body in poses:
            t, q = poses[body].get(step, next(iter(poses[body].values())))
            centre = t + _rotate(q, centre)
        extent = next((np.max(g[k][0]) for k in g if k.endswith(("half_sizes", "radii"))), 0.02)
        colour = np.array(next((g[k][0] for k in g if k.endswith("colors")), 0x808080FF), np.uint32)
        rgba = [((int(colour) >> s) & 255) / 255 for s in (24, 16, 8, 0)]
        if extent > 0.5:  # the floor and tables: a corner would hide the rest
            continue
        ax.scatter(*centre, s=max(4.0, 3e4 * extent**2), color=rgba[:3], alpha=0.9, depthshade=False)
    chain = [f"/scene/link{i}" for i in range(8)] + ["/scene/hand"]  # the arm, base to hand
    joints = np.array([poses[b][step][0] for b in chain if b in poses and step in poses[b]])
    if len(joints) > 1:
        ax.plot(*joints.T, color="0.35", lw=3, alpha=0.7, label="arm (link origins)")
    if step in plan:
        ax.plot(*plan[step].T, color=(1.0, 0.6, 0.0), lw=2.5, label="planned TCP path")
    ax.legend(loc="upper left", fontsize=8)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title=f"{args.recording.name}, step {step}")
    ax.set_box_aspect((1, 1, 0.7))
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out} (step {step} of {len(steps)})")


if __name__ == "__main__":
    main()
