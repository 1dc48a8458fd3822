"""``avg drivers --check ur``: the bring-up table; no controller fails fast in one line."""

from __future__ import annotations

import json
import time

import pytest
from typer.testing import CliRunner

from avgcli.cli.main import app

runner = CliRunner()


def test_check_on_the_twin_reports_every_part_and_moves_nothing() -> None:
    result = runner.invoke(app, ["drivers", "--check", "ur", "--driver-opt", "backend=twin",
                                 "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["ok"] is True and [p["part"] for p in out["parts"]] == ["arm", "hand", "camera",
                                                                       "mic"]
    details = {p["part"]: p["detail"] for p in out["parts"]}
    assert "mode running" in details["arm"] and "moved" not in details["arm"]
    assert "256x256 frame" in details["camera"] and "valid depth" in details["camera"]
    assert "dBFS" in details["mic"]
    moved = runner.invoke(app, ["drivers", "--check", "ur", "--driver-opt", "backend=twin",
                                "--move", "--json"])
    assert moved.exit_code == 0 and "moved home" in moved.stdout


def test_check_without_a_controller_is_one_line_within_10_s() -> None:
    t0 = time.monotonic()
    result = runner.invoke(app, ["drivers", "--check", "ur", "--driver-opt", "host=127.0.0.1",
                                 "--driver-opt", "hand=twin", "--driver-opt", "camera=twin",
                                 "--driver-opt", "mic=twin"])
    assert time.monotonic() - t0 < 10.0
    assert result.exit_code == 1
    errors = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "127.0.0.1:30004" in errors[0]


def test_check_options_refused_and_misused() -> None:
    bad = runner.invoke(app, ["drivers", "--check", "ur", "--driver-opt", "model=ur3"])
    assert bad.exit_code == 2 and "model" in bad.output
    lone = runner.invoke(app, ["drivers", "--move"])
    assert lone.exit_code == 2 and "--check" in lone.output


def test_generic_check_of_the_sim_driver() -> None:
    result = runner.invoke(app, ["drivers", "--check", "sim", "--json"])
    # the sim has no scene before new_scene(): the generic check says so in one row
    out = json.loads(result.stdout)
    assert out["driver"] == "sim" and len(out["parts"]) == 1
    assert result.exit_code == (0 if out["ok"] else 1)


def test_missing_library_message_keeps_the_extra_literal(monkeypatch: pytest.MonkeyPatch) -> None:
    """'.[ur]' must reach the terminal as written (rich would eat "[ur]" as markup)."""
    import sys

    from avgcli.drivers.ur import arm

    monkeypatch.setattr(arm, "probe_tcp", lambda *a: None)  # a controller answers
    monkeypatch.setitem(sys.modules, "rtde_control", None)  # but ur-rtde is not installed
    result = runner.invoke(app, ["drivers", "--check", "ur", "--driver-opt", "hand=twin",
                                 "--driver-opt", "camera=twin", "--driver-opt", "mic=twin"])
    assert result.exit_code == 1
    assert "pip install -e '.[ur]'" in result.output
