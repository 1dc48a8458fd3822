"""``avg check-bands``: a report's figures against the bands they are expected to fall in.

Training on another CPU gives other weights (its arithmetic rounds differently), so a run's
figures are draws, not constants: the demo and the quality gate check each against a band set
from several seeds, never against one exact value. A bands file is JSON::

    {"about": "what the bands are for, how they were set",
     "bands": [{"key": "table3_compare.rows[scene=1].ours.otsr", "low": 0.80, "high": 1.0,
                "what": "Table III OTSR of ours, scene type 1"}, ...]}

``key`` is a path into the report's ``report.json`` (:mod:`avgcli.report`): dotted names, a
list index ``[3]``, or a list element chosen by a field ``[system=ours]`` (compared as text).
A figure is in its band when ``low <= value <= high``; a key the report lacks is a failure
(the step that writes it did not run), never a silent pass.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from avgcli.errors import UsageError

_PART = re.compile(r"([^.\[\]]+)|\[([^\]]+)\]")


@dataclass
class BandResult:
    key: str
    what: str
    low: float
    high: float
    value: float | None
    ok: bool

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def lookup(values: Any, key: str) -> Any:
    """The value at ``key`` (see the module docstring) in ``values``; KeyError when absent."""
    node = values
    for name, sel in _PART.findall(key):
        if name:
            if not isinstance(node, dict) or name not in node:
                raise KeyError(key)
            node = node[name]
        elif sel.lstrip("-").isdigit():
            if not isinstance(node, list) or not -len(node) <= int(sel) < len(node):
                raise KeyError(key)
            node = node[int(sel)]
        else:
            field, _, want = sel.partition("=")
            if not isinstance(node, list):
                raise KeyError(key)
            hits = [e for e in node if isinstance(e, dict) and str(e.get(field)) == want]
            if not hits:
                raise KeyError(key)
            node = hits[0]
    return node


def load_bands(path: Path) -> list[dict[str, Any]]:
    """The ``bands`` list of a bands file; a one-line UsageError for a malformed one."""
    try:
        doc = json.loads(Path(path).read_text())
        bands = doc["bands"]
        for b in bands:
            float(b["low"]), float(b["high"]), str(b["key"])
    except FileNotFoundError:
        raise UsageError(f"--bands {path}: no such file") from None
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(
            f"--bands {path}: not a bands file ({type(e).__name__}: {e}); it needs "
            '{"bands": [{"key": ..., "low": ..., "high": ...}]}'
        ) from None
    return list(bands)


def check_bands(report_dir: Path, bands_file: Path) -> list[BandResult]:
    """Every band of ``bands_file`` checked against ``report_dir/report.json``."""
    rj = Path(report_dir) / "report.json"
    if not rj.is_file():
        raise UsageError(f"{report_dir}: no report.json; run the steps that write the report")
    try:
        values = json.loads(rj.read_text())
    except ValueError as e:
        raise UsageError(f"{rj}: not JSON ({e}); run the report's steps again") from None
    out = []
    for b in load_bands(bands_file):
        key, low, high = str(b["key"]), float(b["low"]), float(b["high"])
        try:
            v = lookup(values, key)
            value = float(v) if v is not None else None
        except (KeyError, TypeError, ValueError):
            value = None
        ok = value is not None and math.isfinite(value) and low <= value <= high
        out.append(BandResult(key, str(b.get("what", key)), low, high, value, ok))
    return out
