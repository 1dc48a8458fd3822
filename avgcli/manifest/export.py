"""Regenerate the checked-in schema and the paper manifest from the pydantic models.

Run ``python -m avgcli.manifest.export`` (or ``make schema``) after changing
:mod:`avgcli.manifest.schema`; a test fails while the files drift from the code.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from avgcli.fsio import atomic_write_text
from avgcli.manifest.paper import paper_manifest
from avgcli.manifest.schema import Manifest

REPO = Path(__file__).resolve().parents[2]
SCHEMA_PATH = REPO / "schemas" / "manifest.schema.json"
PAPER_MANIFEST_PATH = REPO / "datasets" / "paper" / "manifest.json"


def schema_text() -> str:
    schema = Manifest.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "https://github.com/avg-robotics/avg/schemas/manifest.schema.json"
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


def paper_manifest_text() -> str:
    """The shipped paper manifest, with a fixed timestamp so that regeneration is stable."""
    m = paper_manifest()
    data = json.loads(m.model_dump_json())
    stamp = "2026-01-01T00:00:00Z"
    data["provenance"].update(created=stamp, updated=stamp, git_revision=None, host=None)
    return json.dumps(data, indent=2) + "\n"


def main() -> int:
    atomic_write_text(SCHEMA_PATH, schema_text())
    atomic_write_text(PAPER_MANIFEST_PATH, paper_manifest_text())
    print(f"wrote {SCHEMA_PATH.relative_to(REPO)} and {PAPER_MANIFEST_PATH.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
