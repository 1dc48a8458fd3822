"""``avg check-bands``: figures of a report against bands (in, out, missing, malformed)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from avgcli.errors import UsageError
from avgcli.pipeline.bands import check_bands, lookup

VALUES = {
    "table3_compare": {
        "rows": [{"scene": 1, "ours": {"otsr": 0.9}}, {"scene": 2, "ours": {"otsr": 0.7}}]
    },
    "audio": {"best": {"table1": {"average": {"all": 0.88}}}},
}


def _report(tmp_path: Path) -> Path:
    (tmp_path / "rep").mkdir()
    (tmp_path / "rep" / "report.json").write_text(json.dumps(VALUES))
    return tmp_path / "rep"


def _bands(tmp_path: Path, bands: list[dict]) -> Path:
    p = tmp_path / "bands.json"
    p.write_text(json.dumps({"about": "test", "bands": bands}))
    return p


def test_lookup_paths() -> None:
    assert lookup(VALUES, "table3_compare.rows[scene=2].ours.otsr") == 0.7
    assert lookup(VALUES, "table3_compare.rows[0].ours.otsr") == 0.9
    assert lookup(VALUES, "audio.best.table1.average.all") == 0.88
    for bad in ("table3_compare.rows[scene=9].ours.otsr", "audio.paper", "table3_compare.rows[5]"):
        with pytest.raises(KeyError):
            lookup(VALUES, bad)


def test_in_out_and_missing(tmp_path: Path) -> None:
    bands = _bands(tmp_path, [
        {"key": "table3_compare.rows[scene=1].ours.otsr", "low": 0.8, "high": 1.0},
        {"key": "table3_compare.rows[scene=2].ours.otsr", "low": 0.8, "high": 1.0},
        {"key": "online.scene1[system=ours].otsr", "low": 0.0, "high": 1.0},
    ])
    got = check_bands(_report(tmp_path), bands)
    assert [r.ok for r in got] == [True, False, False]
    assert got[1].value == 0.7 and got[2].value is None  # a missing figure never passes


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "avgcli", *args], capture_output=True,
                          text=True, timeout=120)


def test_cli_exit_codes(tmp_path: Path) -> None:
    rep = _report(tmp_path)
    ok = _bands(tmp_path, [{"key": "audio.best.table1.average.all", "low": 0.8, "high": 0.95}])
    r = _cli("check-bands", str(rep), "--bands", str(ok), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["ok"] is True
    out = _bands(tmp_path, [{"key": "audio.best.table1.average.all", "low": 0.9, "high": 0.95,
                             "what": "Table I [ours]"}])
    r = _cli("check-bands", str(rep), "--bands", str(out))
    assert r.returncode == 1 and "OUT" in r.stdout and "Table I [ours]" in r.stdout
    (tmp_path / "broken.json").write_text("{")
    r = _cli("check-bands", str(rep), "--bands", str(tmp_path / "broken.json"))
    assert r.returncode == 2 and "not a bands file" in r.stderr and "Traceback" not in r.stderr


def test_no_report(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"no report\.json"):
        check_bands(tmp_path, _bands(tmp_path, []))
