"""Copy committed result tables into the README and docs, so their numbers are never typed by hand.

A Markdown file marks a place with

    <!-- include benchmarks/results/NAME/report.md -->
    ...
    <!-- end include -->

and this script replaces what stands between the two lines with that file (its first heading left
out). `--check` changes nothing and exits 1 naming every stale place (tests/test_included_results.py
runs it on every commit).

    python scripts/include_results.py [--check]
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = ("README.md", "docs/*.md")
BLOCK = re.compile(r"(<!-- include (?P<path>\S+) -->\n)(?P<body>.*?)(<!-- end include -->)", re.S)


def body(path: Path) -> str:
    """The included text: the file without its first heading line (and the blank line after it)."""
    text = path.read_text()
    return re.sub(r"\A# [^\n]*\n\n?", "", text).rstrip("\n") + "\n"


def included(text: str, root: Path = ROOT) -> str:
    """`text` with every include block filled from its file."""

    def fill(m: re.Match) -> str:
        source = root / m["path"]
        if not source.is_file():
            raise FileNotFoundError(f"an include names {m['path']}, which does not exist")
        return m[1] + body(source) + m[4]

    return BLOCK.sub(fill, text)


def documents(root: Path = ROOT) -> list[Path]:
    return sorted(p for pattern in DOCUMENTS for p in root.glob(pattern))


def stale(root: Path = ROOT) -> list[str]:
    """Every document whose include blocks differ from their files."""
    return [
        str(p.relative_to(root)) for p in documents(root) if included(p.read_text(), root) != p.read_text()
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--check", action="store_true", help="Only report stale documents (exit 1).")
    args = parser.parse_args()
    if args.check:
        late = stale()
        if late:
            sys.exit(
                "stale included results in " + ", ".join(late) + ": run python scripts/include_results.py"
            )
        return
    for p in documents():
        text = p.read_text()
        new = included(text)
        if new != text:
            p.write_text(new)
            print(f"updated {p.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
