"""Planner and refiner checkpoints: a folder that rebuilds its model with nothing else.

    <folder>/model.safetensors   weights
    <folder>/config.json         the PlannerConfig or RefinerConfig (constructor arguments), a kind tag
                                 and, for a refiner, what it was trained with (`trained_with`)
    <folder>/normalizer.json     planner only: state and action statistics from the training data (and,
                                 for a planner on state, object-feature statistics; for one on images,
                                 the light of its training images, `models.exposure.Exposure`)

Training writes this as `<out>/model/` with the resume state beside it in `<out>/resume/`: the
weights again, the optimiser and the step (the refiner's also its target networks, generators and
replay buffer), so that what `--resume` continues from is one unit even when a kill falls between
the two writes. Folders are written under a temporary name and renamed, so a kill never leaves a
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
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import MANIFEST, sha256_file, verify_file
from dsdyn.models.normalizer import Normalizer
from dsdyn.models.planner import FlowMatching, PlannerConfig, build_planner
from dsdyn.models.refiner import Refiner
from dsdyn.models.refiner_config import RefinerConfig

KIND = "dsdyn.planner/1"
FILES = ("model.safetensors", "config.json", "normalizer.json")
REFINER_KIND = "dsdyn.refiner/1"
REFINER_FILES = ("model.safetensors", "config.json")


class CheckpointError(DsdynError):
    """A checkpoint folder that is missing, incomplete or does not match its config."""


@contextlib.contextmanager
def atomic_dir(folder: Path) -> Iterator[Path]:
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


def save_planner(folder: Path, model: FlowMatching, normalizer: Normalizer) -> None:
    with atomic_dir(folder) as tmp:
        state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(state, str(tmp / "model.safetensors"))
        (tmp / "config.json").write_text(json.dumps({"kind": KIND, **asdict(model.cfg)}, indent=2))
        (tmp / "normalizer.json").write_text(json.dumps(normalizer.to_dict(), indent=2))


def planner_folder(path: Path) -> Path:
    """Accept a training output folder or its model/ folder (planners and refiners alike)."""
    path = Path(path)
    return path / "model" if (path / "model" / "config.json").exists() else path


def planner_record(path: Path, kind: str) -> dict[str, str]:
    """A manifest's record of a planner checkpoint a stage read (`kind`: what it was to the stage):
    its folder and the hash of each of its files."""
    folder = planner_folder(path)
    hashes = {f"{f}_sha256": sha256_file(folder / f) for f in FILES}
    return {"kind": kind, "path": str(folder.resolve()), **hashes}


def planner_config(path: Path) -> PlannerConfig:
    """A planner's config from its folder, checked as `load_planner` checks it, without building it."""
    _, raw = _open_checkpoint(path, "planner", FILES, KIND)
    # Checkpoints from before these settings pooled their images and had no auxiliary head.
    raw.setdefault("encoder", "pool")
    raw.setdefault("aux_dim", 0)
    return _config(PlannerConfig, raw)


def load_planner(path: Path, device: str = "cpu") -> tuple[FlowMatching, Normalizer]:
    """Rebuild a planner from its folder; a missing file or wrong shapes is a CheckpointError."""
    model = build_planner(planner_config(path))
    folder = planner_folder(path)
    _load_weights(model, folder)
    normalizer = Normalizer.from_dict(json.loads((folder / "normalizer.json").read_text()))
    return model.to(device), normalizer


def _open_checkpoint(path: Path, what: str, files: tuple[str, ...], kind: str) -> tuple[Path, dict]:
    """The checkpoint folder of `path` and its config.json without the kind tag, checked: a missing
    folder or file, or another kind of checkpoint, is a CheckpointError saying what to do."""
    folder = planner_folder(path)
    path = Path(path)
    for target, old in ((path / "model", path / ".model.old"), (path, path.with_name(f".{path.name}.old"))):
        if not target.exists() and old.is_dir():  # killed between moving it aside and renaming the new one
            raise CheckpointError(
                f"{path}: its {what} checkpoint was being replaced when the run was killed; run the "
                f"same `dsdyn train-{what}` command with --resume to restore it and continue"
            )
    if not folder.is_dir():
        raise CheckpointError(
            f"{path}: no {what} checkpoint there; train one with `dsdyn train-{what} --out {path}`"
        )
    raw = json.loads((folder / "config.json").read_text()) if (folder / "config.json").is_file() else {}
    if raw and raw.get("kind") != kind:  # another kind of checkpoint says so before any missing file
        other = "refiner? see --refiner" if what == "planner" else "planner? see --planner"
        raise CheckpointError(f"{folder}: not a {kind} checkpoint (a {other})")
    missing = [f for f in files if not (folder / f).is_file()]
    if missing:
        raise CheckpointError(
            f"{folder}: incomplete {what} checkpoint (missing {', '.join(missing)}); retrain or resume it"
        )
    run = folder.parent
    if folder.name == "model" and (run / MANIFEST).is_file():  # a finished run recorded its outputs
        outputs = json.loads((run / MANIFEST).read_text()).get("outputs", {})
        fix = f"`dsdyn train-{what} --out {run} --resume` rewrites it from the run's resume state, or retrain"
        for f in files:
            verify_file(folder / f, outputs.get(f), fix)
    raw.pop("kind")
    return folder, raw


def _config(kind, raw: dict):
    """A config dataclass from its JSON (lists back to tuples; keys it does not know ignored)."""
    known = {f.name for f in fields(kind)}
    return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items() if k in known})


def _load_weights(model: torch.nn.Module, folder: Path) -> None:
    try:
        model.load_state_dict(load_file(str(folder / "model.safetensors")), strict=True)
    except SafetensorError as exc:
        raise CheckpointError(
            f"{folder}/model.safetensors is not a readable safetensors file ({exc}); retrain, or rewrite it "
            "with --resume if its run's resume state survives"
        ) from exc
    except (RuntimeError, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0][:200]
        raise CheckpointError(f"{folder}/model.safetensors does not match its config.json ({first})") from exc


def save_refiner(folder: Path, model: Refiner, trained_with: dict) -> None:
    """Weights and constructor config of a refiner, and what it was trained with (planner hash,
    delay, horizon, method) under `trained_with`."""
    with atomic_dir(folder) as tmp:
        state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(state, str(tmp / "model.safetensors"))
        config = {"kind": REFINER_KIND, **asdict(model.cfg), "trained_with": trained_with}
        (tmp / "config.json").write_text(json.dumps(config, indent=2))


def load_refiner(path: Path, device: str = "cpu") -> tuple[Refiner, dict]:
    """Rebuild a refiner from its folder (or its training output folder): the model and its
    `trained_with` record. A missing file or wrong shapes is a CheckpointError."""
    folder, raw = _open_checkpoint(path, "refiner", REFINER_FILES, REFINER_KIND)
    trained_with = raw.pop("trained_with", {})
    model = Refiner(_config(RefinerConfig, raw))
    _load_weights(model, folder)
    return model.to(device), trained_with


def save_resume(folder: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, step: int) -> None:
    """Weights, optimiser state and step, as one folder (tensors and numbers only; loaded with
    weights_only=True)."""
    with atomic_dir(folder) as tmp:
        state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(state, str(tmp / "weights.safetensors"))
        torch.save(optimizer.state_dict(), tmp / "optimizer.pt")
        (tmp / "state.json").write_text(json.dumps({"step": step}))


def load_resume(folder: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer) -> int:
    """Restore what `save_resume` wrote into `model` and `optimizer`; returns the step. A resume
    folder from before it held the weights leaves `model` as the caller loaded it (from model/)."""
    folder = Path(folder)
    try:
        if (folder / "weights.safetensors").is_file():
            model.load_state_dict(load_file(str(folder / "weights.safetensors")), strict=True)
        optimizer.load_state_dict(torch.load(folder / "optimizer.pt", weights_only=True))
        return int(json.loads((folder / "state.json").read_text())["step"])
    except (OSError, KeyError, ValueError, RuntimeError, SafetensorError) as exc:
        raise CheckpointError(
            f"{folder}: unreadable resume state ({exc}); use --overwrite to start again"
        ) from exc
