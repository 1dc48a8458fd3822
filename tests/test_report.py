"""The report folder: sections and values from several commands end up in one report."""

from __future__ import annotations

import json
from pathlib import Path

from avgcli.report import Report


def test_two_writers_keep_each_others_sections(tmp_path: Path) -> None:
    """eval-offline and run-task open the same report folder at once (as `make demo` runs
    them); whichever writes last must not drop the other's sections or values."""
    a = Report(tmp_path, title="demo")
    b = Report(tmp_path, title="demo")  # opened before a writes: it has not seen a's section
    a.add_section("Table III", "| a |")
    a.set("table3.rows", 6)
    a.write()
    b.add_section("Online", "| b |")
    b.set("online.scene1", 0.9)
    b.write()
    md = (tmp_path / "report.md").read_text()
    assert "## Table III" in md and "## Online" in md
    assert md.index("## Table III") < md.index("## Online")
    values = json.loads((tmp_path / "report.json").read_text())
    assert values == {"table3": {"rows": 6}, "online": {"scene1": 0.9}}


def test_rerun_replaces_its_section_in_place(tmp_path: Path) -> None:
    r = Report(tmp_path)
    r.add_section("Table I", "old")
    r.add_section("Table III", "x")
    r.write()
    again = Report(tmp_path)
    again.add_section("Table I", "new")
    again.write()
    md = (tmp_path / "report.md").read_text()
    assert "new" in md and "old" not in md
    assert md.index("## Table I\n") < md.index("## Table III")
