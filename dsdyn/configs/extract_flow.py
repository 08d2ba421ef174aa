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
    workers: int = 1
    overwrite: bool = False
    resume: bool = False


RUN_OPTIONS = ("workers", "overwrite", "resume", "out")
"""Fields that change how a run goes, not what it makes."""
