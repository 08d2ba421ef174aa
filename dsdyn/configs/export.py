"""Configuration of `dsdyn export`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ExportLerobotConfig:
    """A demonstrations (or DAgger) dataset as a LeRobotDataset v3.0 folder."""

    dataset: Path = Path("data/demos")
    """Dataset written by generate-demos (never modified)."""
    out: Path = Path("data/lerobot")
    """The LeRobotDataset folder (meta/, data/, videos/), with dsdyn's config.json and manifest.json."""
    tasks: tuple[str, ...] | None = None
    """Only these tasks (None: every task of the dataset)."""
    include_failed: bool = False
    """Also export the expert episodes that failed (what training leaves out by default)."""
    crf: int = 18
    """H.264 quality of the videos (0 lossless .. 51; 18: visually lossless)."""
    overwrite: bool = False
    resume: bool = False
    """Never set by the command line: an export is redone whole (minutes), not resumed."""


RUN_OPTIONS = ("overwrite", "resume", "out")
"""Fields that change how a run goes, not what it makes."""
