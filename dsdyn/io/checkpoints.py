"""Planner checkpoints: a folder that rebuilds its model with nothing else.

    <folder>/model.safetensors   weights
    <folder>/config.json         the PlannerConfig (constructor arguments) and a kind tag
    <folder>/normalizer.json     state and action statistics from the training data

Training writes this as `<out>/model/` with the resume state (optimiser, step) beside it in
`<out>/resume/`. Folders are written under a temporary name and renamed, so a kill never leaves a
half-written checkpoint in place.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator
from dataclasses import asdict, fields
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from dsdyn.errors import DsdynError
from dsdyn.models.normalizer import Normalizer
from dsdyn.models.planner import FlowPlanner, PlannerConfig

KIND = "dsdyn.planner/1"
FILES = ("model.safetensors", "config.json", "normalizer.json")


class CheckpointError(DsdynError):
    """A checkpoint folder that is missing, incomplete or does not match its config."""


@contextlib.contextmanager
def _atomic_dir(folder: Path) -> Iterator[Path]:
    """Yield an empty temporary folder that replaces `folder` only if the block finishes."""
    folder = Path(folder)
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = folder.with_name(f".{folder.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if folder.exists():
        os.replace(folder, old)
    os.replace(tmp, folder)
    shutil.rmtree(old, ignore_errors=True)


def save_planner(folder: Path, model: FlowPlanner, normalizer: Normalizer) -> None:
    with _atomic_dir(folder) as tmp:
        state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(state, str(tmp / "model.safetensors"))
        (tmp / "config.json").write_text(json.dumps({"kind": KIND, **asdict(model.cfg)}, indent=2))
        (tmp / "normalizer.json").write_text(json.dumps(normalizer.to_dict(), indent=2))


def planner_folder(path: Path) -> Path:
    """Accept a training output folder or its model/ folder."""
    path = Path(path)
    return path / "model" if (path / "model" / "config.json").exists() else path


def load_planner(path: Path, device: str = "cpu") -> tuple[FlowPlanner, Normalizer]:
    """Rebuild a planner from its folder; a missing file or wrong shapes is a CheckpointError."""
    folder = planner_folder(path)
    if not folder.is_dir():
        raise CheckpointError(
            f"{path}: no planner checkpoint there; train one with `dsdyn train-planner --out {path}`"
        )
    missing = [f for f in FILES if not (folder / f).is_file()]
    if missing:
        raise CheckpointError(
            f"{folder}: incomplete planner checkpoint (missing {', '.join(missing)}); retrain or resume it"
        )
    raw = json.loads((folder / "config.json").read_text())
    if raw.pop("kind", None) != KIND:
        raise CheckpointError(f"{folder}: not a {KIND} checkpoint")
    known = {f.name for f in fields(PlannerConfig)}
    cfg = PlannerConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items() if k in known})
    model = FlowPlanner(cfg)
    try:
        state = load_file(str(folder / "model.safetensors"))
        model.load_state_dict(state, strict=True)
    except (RuntimeError, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0][:200]
        raise CheckpointError(f"{folder}/model.safetensors does not match its config.json ({first})") from exc
    normalizer = Normalizer.from_dict(json.loads((folder / "normalizer.json").read_text()))
    return model.to(device), normalizer


def save_resume(folder: Path, optimizer: torch.optim.Optimizer, step: int) -> None:
    """Optimiser state and step (tensors and numbers only; loaded with weights_only=True)."""
    with _atomic_dir(folder) as tmp:
        torch.save(optimizer.state_dict(), tmp / "optimizer.pt")
        (tmp / "state.json").write_text(json.dumps({"step": step}))


def load_resume(folder: Path, optimizer: torch.optim.Optimizer) -> int:
    folder = Path(folder)
    try:
        optimizer.load_state_dict(torch.load(folder / "optimizer.pt", weights_only=True))
        return int(json.loads((folder / "state.json").read_text())["step"])
    except (OSError, KeyError, ValueError, RuntimeError) as exc:
        raise CheckpointError(
            f"{folder}: unreadable resume state ({exc}); use --overwrite to start again"
        ) from exc
