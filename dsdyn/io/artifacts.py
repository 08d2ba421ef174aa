"""Output folders every stage writes the same way: atomic files, config.json, manifest.json.

A stage's folder counts as complete only once its manifest.json exists, and the manifest is written
last; a crashed run therefore never leaves a folder that looks finished.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import platform
import shutil
import subprocess
import sys
from collections.abc import Iterator
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from dsdyn.errors import DsdynError

MANIFEST = "manifest.json"
CONFIG = "config.json"
_PACKAGES = ("dsdyn", "mujoco", "numpy", "torch", "mcap", "opencv-python-headless", "gymnasium")


log = logging.getLogger(__name__)


class OutputExists(DsdynError):
    """The output folder exists and neither --overwrite nor --resume was given."""


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


class DamagedFile(DsdynError):
    """A file whose bytes are not those its manifest recorded."""


_verified: dict[tuple[str, int, int], str] = {}
"""sha256 of files already hashed by this process, by (path, size, mtime): each is read once."""


def file_sha256(path: Path) -> str:
    """`sha256_file`, computed once per process for a file that has not changed size or mtime."""
    st = Path(path).stat()
    key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)
    if key not in _verified:
        _verified[key] = sha256_file(path)
    return _verified[key]


def damaged(path: Path, sha256: str | None) -> bool:
    """Whether `path` exists but its bytes are not the ones its manifest recorded (`sha256`; None:
    nothing recorded, nothing to compare)."""
    return sha256 is not None and Path(path).is_file() and file_sha256(path) != sha256


def verify_file(path: Path, sha256: str | None, fix: str) -> None:
    """DamagedFile naming `path` if it is `damaged`; `fix` says what to run."""
    if damaged(path, sha256):
        raise DamagedFile(f"{path}: damaged (its sha256 is not the one its manifest recorded); {fix}")


PREVIOUS = ".manifest.previous.json"
"""Where `begin_output` keeps a resumed folder's last manifest until the new one is written: the
folder reads as incomplete meanwhile, and the recorded hashes survive a crash of the resume."""


def recorded_hashes(out: Path) -> dict[str, str]:
    """file -> sha256 of the episodes in `out`'s last manifest (the current one, or the one a resume
    set aside), so that --resume can tell a damaged file from a good one."""
    path = next((p for p in (Path(out) / MANIFEST, Path(out) / PREVIOUS) if p.is_file()), None)
    if path is None:
        return {}
    try:
        entries = json.loads(path.read_text()).get("episodes", [])
    except (ValueError, AttributeError):
        return {}
    return {e["file"]: e["sha256"] for e in entries if isinstance(e, dict) and "sha256" in e}


def temp_sibling(path: Path) -> Path:
    """A hidden temporary name next to `path`, unique to this process (what `--resume` ignores)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary sibling of `path`; it replaces `path` only if the block finishes."""
    tmp = temp_sibling(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json_atomic(path: Path, obj: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, default=_jsonable) + "\n")


def recover_interrupted(out: Path) -> list[str]:
    """Undo what a killed writer left in `out` (at any depth): a folder swap stopped halfway (its
    previous version `.NAME.old` is put back where NAME is missing, dropped where NAME is there) and
    temporary files or folders (`.NAME.PID.tmp`). Returns what it did, one line each."""
    done = []
    for old in sorted(Path(out).rglob(".*.old")):
        target = old.with_name(old.name[1 : -len(".old")])
        if target.exists():
            shutil.rmtree(old) if old.is_dir() else old.unlink()
            done.append(f"removed {old}")
        else:
            os.replace(old, target)
            done.append(f"restored {target} from an interrupted swap")
    for tmp in sorted(Path(out).rglob(".*.tmp"), reverse=True):
        if tmp.exists():
            shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()
            done.append(f"removed {tmp}")
    return done


def prepare_output(out: Path, *, overwrite: bool, resume: bool, what: str) -> None:
    """Make `out` ready for a stage: refuse to clobber it unless told how to treat what is there."""
    out = Path(out)
    if overwrite and resume:
        raise DsdynError("--overwrite and --resume exclude each other; pick one")
    if out.exists() and any(out.iterdir()):
        if overwrite:
            shutil.rmtree(out)
        elif not resume:
            raise OutputExists(
                f"{out} already exists; pass --overwrite to replace it "
                f"or --resume to continue the {what} there"
            )
        else:
            for line in recover_interrupted(out):
                log.info("%s", line)
    out.mkdir(parents=True, exist_ok=True)


def begin_output(
    out: Path, cfg: Any, *, run_options: tuple[str, ...], what: str, legacy: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Open a stage's output folder: refuse or clear it as told, check a resume matches, write
    config.json, and set any old manifest aside (the folder is incomplete until the new one lands; a
    resume keeps it as PREVIOUS for its recorded hashes).
    `legacy` holds what a setting was in effect before it existed, where that is not its default
    now (a folder made then did not record it). Returns the settings written."""
    prepare_output(out, overwrite=cfg.overwrite, resume=cfg.resume, what=what)
    settings = config_dict(cfg)
    check_resumable(out, settings, run_options, defaults={**_defaults(cfg), **(legacy or {})})
    write_json_atomic(Path(out) / CONFIG, settings)
    manifest = Path(out) / MANIFEST
    if cfg.resume and manifest.is_file():
        os.replace(manifest, Path(out) / PREVIOUS)  # never lose the old one before the new one lands
    manifest.unlink(missing_ok=True)
    return settings


def load_manifest(root: Path, schema: str, what: str, command: str) -> dict[str, Any]:
    """A finished stage's manifest, checked to be of `schema`; otherwise one line saying what to run."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DsdynError(
            f"{root}: no manifest.json (not a {what}, or its run did not finish); run or resume `{command}`"
        )
    manifest = json.loads(path.read_text())
    if manifest.get("schema") != schema:
        raise DsdynError(
            f"{root}: not a {what} (schema {manifest.get('schema')!r}); give the output of `{command}`"
        )
    return manifest


def config_dict(cfg: Any) -> dict[str, Any]:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=_jsonable))


def _defaults(cfg: Any) -> dict[str, Any]:
    """The JSON form of a config dataclass's default values, a nested config's (a planner's model)
    included (fields without one are left out)."""
    found = {}
    for f in dataclasses.fields(cfg):
        if f.default is not dataclasses.MISSING:
            found[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            found[f.name] = f.default_factory()
    return json.loads(json.dumps(found, default=_jsonable))


RENAMED = {"horizon": "execute", "rollout_horizon": "rollout_execute"}
"""Top-level settings under their old names (runs made before the rename): the execution horizon K
was `horizon`, the word the planner's chunk length H keeps."""


def check_resumable(
    out: Path, cfg: dict[str, Any], ignore: tuple[str, ...], defaults: dict[str, Any] | None = None
) -> None:
    """On --resume, the settings that shape the artifact must match those it was started with. A
    setting the folder's config.json lacks (it was made before the setting existed) counts as its
    value in `defaults`, in a nested config too."""
    path = Path(out) / CONFIG
    if not path.exists():
        return
    stored = {RENAMED.get(k, k): v for k, v in json.loads(path.read_text()).items()}
    defaults = defaults or {}
    before = {**defaults, **stored}
    for k, v in stored.items():  # a nested config (the model) older than some of its fields
        if isinstance(v, dict) and isinstance(defaults.get(k), dict):
            before[k] = {**defaults[k], **v}
    before = {k: v for k, v in before.items() if k not in ignore}
    now = {k: v for k, v in cfg.items() if k not in ignore}
    changed = sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))
    if changed:
        raise DsdynError(
            f"cannot resume {out}: it was made with different settings ({', '.join(changed)}); "
            "use the same options or --overwrite"
        )


def write_manifest(
    out: Path, schema: str, stage: str, settings: dict[str, Any], seed: int | None, **fields: Any
) -> None:
    """A stage's last write: `out/manifest.json` with its schema, stage, settings, provenance (seed,
    versions, git revision, command, host, time) and whatever else the stage records (`fields`:
    inputs and their hashes, outputs, final metrics, episodes)."""
    write_json_atomic(
        Path(out) / MANIFEST,
        {"schema": schema, "stage": stage, "config": settings, **provenance(seed), **fields},
    )
    (Path(out) / PREVIOUS).unlink(missing_ok=True)


def provenance(seed: int | None) -> dict[str, Any]:
    """What made an artifact: versions, git revision, host, time, seed."""
    versions = {"python": platform.python_version()}
    for name in _PACKAGES:
        with contextlib.suppress(metadata.PackageNotFoundError):
            versions[name] = metadata.version(name)
    return {
        "seed": seed,
        "versions": versions,
        "git_revision": _git_revision(),
        "command": " ".join(Path(sys.argv[0]).name if i == 0 else a for i, a in enumerate(sys.argv)),
        "host": platform.node(),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def _git_revision() -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj):
        return dataclasses.asdict(obj)
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
