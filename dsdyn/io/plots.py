"""What every figure of dsdyn shares: a headless pyplot, the JSON-lines logs the curves are read
from, one look per method that stays the same in every plot, and PNGs written atomically."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dsdyn.io.artifacts import atomic_path

MARKERS = "osD^vP*Xph<>"


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed), imported only when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def read_log(path: Path) -> list[dict[str, Any]]:
    """The rows of a JSON-lines log; a line torn by a kill (not valid JSON) is skipped."""
    rows = []
    for line in Path(path).read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def save_figure(fig, png: Path, dpi: int = 100) -> None:
    """Lay out, write `png` whole or not at all, and close the figure."""
    fig.tight_layout()
    with atomic_path(Path(png)) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    pyplot().close(fig)


def method_style(method: str) -> dict[str, Any]:
    """Colour, marker and legend label of an eval method: a fixed one per method (its place in
    `METHODS`), distinct across all of them, named as the paper names it."""
    from dsdyn.runtime.methods import METHODS

    plt = pyplot()
    names = list(METHODS)
    k = names.index(method) if method in names else len(names)
    colours = plt.get_cmap("tab20").colors
    label = METHODS[method].label if method in METHODS and METHODS[method].label else method
    return {"color": colours[(2 * k + k // 10) % 20], "marker": MARKERS[k % len(MARKERS)], "label": label}
