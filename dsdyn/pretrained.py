"""Trained policies that ship with dsdyn, by name: `--planner dynbench-v1 --refiner dynbench-v1`.

Each lives in the repository's `pretrained/NAME/` folder, a `planner/` and where it has one a
`refiner/`, each a trained run cut to what loading needs: `model/` (the checkpoint as train-planner or
train-refiner wrote it), the run's `config.json`, and a `manifest.json` of schema SCHEMA naming every
file with its sha256, what made the run (commit, command, time), its final metrics and, for a planner,
the demonstration seeds it was trained on (eval refuses to score on them). `scripts/ship_policy.py`
writes one from a finished run; the manifest is checked on load (`check`).
"""

from __future__ import annotations

import json
from pathlib import Path

from dsdyn.errors import DsdynError

ROOT = Path(__file__).resolve().parents[1] / "pretrained"
SCHEMA = "dsdyn.pretrained/1"
KINDS = ("planner", "refiner")


def names() -> list[str]:
    """The shipped policies' names (folders of ROOT with a planner)."""
    return sorted(p.parent.parent.name for p in ROOT.glob("*/planner/manifest.json"))


def resolve(path: Path | str | None, kind: str) -> Path | str | None:
    """`path` where it is a folder, a URL or None; else the shipped `kind` of that name (checked against
    its manifest), or `path` unchanged where none ships (the loader then names what is missing)."""
    if path is None or "://" in str(path) or Path(path).exists():
        return path
    folder = ROOT / str(path) / kind
    if not (folder / "manifest.json").is_file():
        return path
    check(folder)
    return folder


def check(folder: Path) -> dict:
    """A shipped policy's manifest, after checking every file it names against its sha256."""
    from dsdyn.io.artifacts import sha256_file

    manifest = json.loads((folder / "manifest.json").read_text())
    if manifest.get("schema") != SCHEMA:
        raise DsdynError(f"{folder}: not a shipped policy (manifest schema {manifest.get('schema')!r})")
    for name, digest in manifest["files"].items():
        if not (folder / name).is_file() or sha256_file(folder / name) != digest:
            raise DsdynError(
                f"{folder / name} does not match its manifest; restore it with `git checkout -- {folder}`"
            )
    return manifest
