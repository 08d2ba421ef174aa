"""Configuration of `dsdyn extract-flow`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from dsdyn.flow.backends import FlowSpec


@dataclass(frozen=True)
class ExtractFlowConfig:
    """How to compute optical flow for a demonstration dataset."""

    input: Path = Path("data/demos")
    """Dataset written by generate-demos (never modified)."""
    out: Path = Path("data/flow")
    """Flow dataset: one MCAP per source episode plus manifest.json and config.json."""
    flow: FlowSpec = field(default_factory=FlowSpec)
    """Backend, quality, stride and the polar map's normalising speed."""
    cameras: tuple[str, ...] = ("front", "wrist")
    previews: int | None = 3
    """Episodes of each task (the first ones) that also carry the polar-mapped flow as JPEG images, to
    watch in Foxglove; None: every episode. Training reads the raw flow only; a preview costs about a
    fifth of the stage's time a frame (benchmarks/flow_speed.py)."""
    workers: int = 1
    overwrite: bool = False
    resume: bool = False


RUN_OPTIONS = ("workers", "overwrite", "resume", "out")
"""Fields that change how a run goes, not what it makes."""
