"""What a saved ``.rrd`` holds, read back with Rerun's own tools.

:func:`summary` uses the SDK's chunk reader; :func:`verify` runs ``rerun rrd verify``.
Both are used by the tests and by ``avg view --json``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from avgcli.view import import_rerun


def summary(path: Path) -> dict[str, dict[str, Any]]:
    """Per entity path: ``{"rows": n, "components": [...], "times": {timeline: [values]}}``
    (sequence values as ints, timestamps as nanoseconds), the static properties left out."""
    import_rerun()
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, Any]] = {}
    for chunk in RrdReader(str(path)).store().stream():
        entity = str(chunk.entity_path)
        if entity.startswith("/__"):
            continue
        e = out.setdefault(entity, {"rows": 0, "components": set(), "times": {}})
        e["rows"] += chunk.num_rows
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                e["components"].add(name)
        for tl in chunk.timeline_names:
            vals = [_int(v) for v in batch.column(tl).to_pylist()]
            e["times"].setdefault(tl, []).extend(vals)
    for e in out.values():
        e["components"] = sorted(e["components"])
        e["times"] = {k: sorted(v) for k, v in e["times"].items()}
    return out


def _int(v: Any) -> Any:
    if hasattr(v, "value"):  # pyarrow / pandas timestamps
        return int(v.value)
    if hasattr(v, "timestamp"):
        return int(v.timestamp() * 1e9)
    return v


def rerun_cli() -> str:
    """Path of the ``rerun`` command that came with the SDK."""
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the `rerun` command is not installed; pip install rerun-sdk")
    return found


def verify(path: Path, timeout_s: float = 120.0) -> tuple[bool, str]:
    """Run ``rerun rrd verify FILE`` (usage reporting off); returns (ok, its output)."""
    env = {**os.environ, "CI": "1"}
    env.pop("FORCE_RERUN_ANALYTICS", None)
    p = subprocess.run(
        [rerun_cli(), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
        check=False,
    )
    return p.returncode == 0, (p.stdout + p.stderr).strip()
