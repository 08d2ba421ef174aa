"""Name lookups in registry dicts, with the valid names (and the closest one) in the error."""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import TypeVar

from dsdyn.errors import DsdynError

T = TypeVar("T")


class UnknownName(DsdynError, KeyError):
    """A name that is not in a registry."""

    def __str__(self) -> str:
        return str(self.args[0])


def lookup(registry: Mapping[str, T], name: str, kind: str) -> T:
    """Return `registry[name]`, or raise UnknownName listing the valid names."""
    if name in registry:
        return registry[name]
    close = difflib.get_close_matches(name, list(registry), n=1)
    hint = f" Did you mean '{close[0]}'?" if close else ""
    raise UnknownName(f"unknown {kind} '{name}'.{hint} Valid: {', '.join(sorted(registry))}")
