"""A small report writer shared by the evaluation steps.

A report is a folder::

    report.md     sections in the order they were added, figures linked
    report.json   every value set with :meth:`Report.set` (nested keys with dots)
    *.png         figures (matplotlib, Agg backend)

Steps add to one report without knowing about each other::

    rep = Report(Path("reports/offline"))
    rep.add_section("Table I", markdown_table)
    rep.add_figure("confusion", fig)
    rep.set("table1.average.all", 0.73)
    rep.write()

Opening an existing folder keeps what earlier steps wrote there (their sections and values),
so ``eval-offline --audio-only`` and ``--grounding-only`` can fill the same report. Every
file is written atomically.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from avgcli.fsio import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    file_lock,
    finite,
)

_STATE = ".report-sections.json"


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A GitHub-flavoured Markdown table."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


@dataclass
class Report:
    folder: Path
    title: str = "avg report"
    sections: list[dict[str, str]] = field(default_factory=list)
    values: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.folder = Path(self.folder)
        self._changes: list[tuple[str, Any]] = []  # what this process added, in order
        self._load()

    def _load(self) -> None:
        state = self.folder / _STATE
        if state.is_file():
            try:
                self.sections = json.loads(state.read_text())
            except ValueError:
                self.sections = []
        rj = self.folder / "report.json"
        if rj.is_file():
            try:
                self.values = json.loads(rj.read_text())
            except ValueError:
                self.values = {}

    def add_section(self, title: str, markdown: str) -> None:
        """Add (or replace, by title) a section."""
        self._changes.append(("section", (title, markdown)))
        self._add_section(title, markdown)

    def _add_section(self, title: str, markdown: str) -> None:
        for s in self.sections:
            if s["title"] == title:  # a re-run replaces its section in place
                s["markdown"] = markdown
                return
        self.sections.append({"title": title, "markdown": markdown})

    def add_figure(self, name: str, fig: Any, caption: str = "") -> str:
        """Save a matplotlib figure as ``<name>.png``; returns the Markdown image link."""
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.folder / f"{name}.png", buf.getvalue())
        import matplotlib.pyplot as plt

        plt.close(fig)
        return f"![{caption or name}]({name}.png)"

    def set(self, key: str, value: Any) -> None:
        """Set a value in report.json; ``a.b.c`` nests."""
        self._changes.append(("value", (key, value)))
        self._set(key, value)

    def _set(self, key: str, value: Any) -> None:
        node = self.values
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value

    def write(self) -> Path:
        """Write ``report.md`` and ``report.json``. Under a lock, the folder's current state
        is re-read and this report's sections and values are applied on top, so two commands
        writing one report folder at once (`make demo` runs eval-offline beside run-task)
        keep each other's sections."""
        self.folder.mkdir(parents=True, exist_ok=True)
        with file_lock(self.folder / ".report.lock"):
            self._load()
            for kind, change in self._changes:
                if kind == "section":
                    self._add_section(*change)
                else:
                    self._set(*change)
            md = [f"# {self.title}", ""]
            for s in self.sections:
                md += [f"## {s['title']}", "", s["markdown"].rstrip(), ""]
            atomic_write_text(self.folder / "report.md", "\n".join(md))
            atomic_write_json(self.folder / "report.json", finite(self.values))  # null, not NaN
            atomic_write_json(self.folder / _STATE, self.sections)
        return self.folder / "report.md"


def figure(width: float = 6.0, height: float = 4.0) -> tuple[Any, Any]:
    """A matplotlib figure on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(width, height))
