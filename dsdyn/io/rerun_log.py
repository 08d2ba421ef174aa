"""Rerun recordings of rollouts (eval and deploy): images and scalar series per control step."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class RerunRecorder:
    """A `.rrd` file written headless with rerun-sdk; `log` one control step at a time."""

    def __init__(self, path: Path, app: str = "dsdyn"):
        import rerun as rr

        self.rr, self.path = rr, Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(app)
        self.rec.save(str(self.path))

    def log(self, step: int, images: dict[str, np.ndarray], scalars: dict[str, np.ndarray]) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=step)
        for name, image in images.items():
            rec.log(name, rr.Image(image))
        for name, values in scalars.items():
            rec.log(name, rr.Scalars(np.atleast_1d(np.asarray(values, float))))

    def finish(self, success: bool) -> None:
        self.rec.log("success", self.rr.Scalars([float(success)]))
        self.rec.flush()
