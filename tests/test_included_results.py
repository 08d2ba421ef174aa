"""The README's and docs' included result tables are the committed files' (scripts/include_results.py)."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("include_results", ROOT / "scripts" / "include_results.py")
include_results = importlib.util.module_from_spec(spec)
spec.loader.exec_module(include_results)


def test_every_included_table_matches_its_committed_file():
    assert include_results.stale() == [], "run python scripts/include_results.py"


def test_an_include_is_filled_from_its_file_and_a_missing_file_is_named(tmp_path):
    (tmp_path / "r.md").write_text("# Title\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    doc = "before\n<!-- include r.md -->\nold numbers\n<!-- end include -->\nafter\n"
    filled = include_results.included(doc, tmp_path)
    assert (
        filled
        == "before\n<!-- include r.md -->\n| a | b |\n|---|---|\n| 1 | 2 |\n<!-- end include -->\nafter\n"
    )
    assert include_results.included(filled, tmp_path) == filled
    with pytest.raises(FileNotFoundError, match="gone.md"):
        include_results.included(doc.replace("r.md", "gone.md"), tmp_path)
