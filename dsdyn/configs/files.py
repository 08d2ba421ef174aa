"""A config dataclass read back from JSON: a run's config.json or `--print-config`'s output, as the
config that wrote it (nested configs, tuples and paths restored), for `--config FILE`."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from dsdyn.errors import DsdynError

T = TypeVar("T")


def read_config(kind: type[T], path: Path) -> T:
    """The `kind` config in the JSON file `path` (or `path`/config.json, a run's folder); a missing or
    unreadable file, or a key `kind` does not have (another command's config), is a DsdynError."""
    path = Path(path)
    file = path / "config.json" if path.is_dir() else path
    try:
        raw = json.loads(file.read_text())
    except FileNotFoundError:
        raise DsdynError(
            f"--config {path}: no such file; give a run's config.json or --print-config's output"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DsdynError(f"--config {file}: not a readable JSON file ({exc})") from exc
    if not isinstance(raw, dict):
        raise DsdynError(f"--config {file}: not a JSON object of settings")
    return from_json(kind, raw, f"--config {file}")


def from_json(kind: type[T], raw: dict[str, Any], where: str) -> T:
    """`kind` from its JSON form (`dsdyn.io.artifacts.config_dict`'s); a field the JSON lacks keeps its
    default (a file written before the field existed). `where` names the JSON's source in errors."""
    hints = typing.get_type_hints(kind)
    names = {f.name for f in dataclasses.fields(kind)}
    unknown = sorted(set(raw) - names)
    if unknown:
        more = f" and {len(unknown) - 4} more" if len(unknown) > 4 else ""
        raise DsdynError(
            f"{where}: {', '.join(unknown[:4])}{more} are not settings of this command "
            "(another command's config?)"
        )
    return kind(**{k: _value(hints[k], v, f"{where}: {k}") for k, v in raw.items()})


def _value(hint: Any, v: Any, where: str) -> Any:
    if v is None:
        return None
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    for option in options:
        if dataclasses.is_dataclass(option) and isinstance(v, dict):
            return from_json(option, v, where)
        if typing.get_origin(option) is tuple and isinstance(v, list):
            items = typing.get_args(option)
            return tuple(
                _value(items[0] if items[-1] is Ellipsis else items[i], x, where) for i, x in enumerate(v)
            )
    if Path in options and isinstance(v, str) and not (str in options and "://" in v):
        return Path(v)
    if float in options and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    return v


def with_settings(kind: type[T], cfg: T, items: list[str]) -> T:
    """`cfg` with each `FIELD=VALUE` of `items` set (`--set`): a nested field as `model.FIELD`, the
    value as JSON where it parses (0.5, true, ["front"]), else as text."""
    from dsdyn.io.artifacts import config_dict

    raw = config_dict(cfg)
    for item in items:
        path, eq, text = item.partition("=")
        if not eq or not path:
            raise DsdynError(f"--set takes FIELD=VALUE (e.g. model.keypoint_spread=true), not {item!r}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        *groups, leaf = path.split(".")
        node = raw
        for group in groups:
            if not isinstance(node.get(group), dict):
                raise DsdynError(f"--set {item}: {group} is not a group of settings (see --print-config)")
            node = node[group]
        if leaf not in node:
            raise DsdynError(f"--set {item}: no setting {path} (see --print-config)")
        node[leaf] = value
    return from_json(kind, raw, "--set")
