"""Driver plugins: discovery through the `avgcli.drivers` entry-point group, options, errors."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from avgcli.drivers.base import Driver
from avgcli.drivers.registry import available, load_class, make_driver, parse_options
from avgcli.errors import UsageError

PLUGIN = textwrap.dedent(
    '''
    from avgcli.drivers.base import Clip, Driver, Frame
    import numpy as np

    class LabDriver(Driver):
        name = "mylab"
        description = "a lab's own arm"

        def __init__(self, options=None):
            super().__init__(options)
            self.host = self.options.get("host", "localhost")
            if self.host == "bad":
                raise ValueError("host=bad is not reachable")

        def capture(self):
            return Frame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32), 0.0)

        def pick(self, target): pass
        def perform(self, action):
            return Clip(np.zeros(160, np.float32), 16000, action.name, 0.0, 0.01)
        def place(self, target): pass
        def put_back(self): pass
        def home(self): pass
    '''
)


@pytest.fixture
def lab_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A lab package installed the way pip would: a module plus a dist-info entry point."""
    (tmp_path / "mylab_avg.py").write_text(PLUGIN)
    info = tmp_path / "mylab_avg-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mylab-avg\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[avgcli.drivers]\nmylab = mylab_avg:LabDriver\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_builtins_are_listed_and_load() -> None:
    found = available()
    assert {"sim", "replay"} <= set(found)
    assert issubclass(load_class("sim"), Driver)
    assert issubclass(load_class("replay"), Driver)


def test_entry_point_plugin_is_discovered(lab_plugin: Path) -> None:
    found = available()
    assert found["mylab"].source == "mylab-avg"
    drv = make_driver("mylab", {"host": "10.0.0.2"})
    assert drv.name == "mylab" and drv.host == "10.0.0.2"  # type: ignore[attr-defined]
    with drv:
        assert drv.capture().rgb.shape == (4, 4, 3)


def test_plugin_bad_option_is_a_usage_error(lab_plugin: Path) -> None:
    with pytest.raises(UsageError, match="host=bad is not reachable"):
        make_driver("mylab", {"host": "bad"})


def test_cli_lists_plugin(lab_plugin: Path) -> None:
    env = {"PYTHONPATH": str(lab_plugin), "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-m", "avgcli", "drivers", "--json"],
        capture_output=True, text=True, env=env, check=True,
    )
    names = {d["name"]: d for d in json.loads(out.stdout)["drivers"]}
    assert names["mylab"]["loads"] and names["mylab"]["description"] == "a lab's own arm"


def test_unknown_driver_suggests_closest() -> None:
    with pytest.raises(UsageError, match="did you mean 'sim'"):
        load_class("simm")


def test_parse_options() -> None:
    opts = parse_options(["preset=clean", "fail_after = 3"])
    assert opts == {"preset": "clean", "fail_after": "3"}
    with pytest.raises(UsageError, match="key=value"):
        parse_options(["preset"])


def test_sim_rejects_unknown_preset() -> None:
    with pytest.raises(UsageError, match="preset='loud'"):
        make_driver("sim", {"preset": "loud"})


def test_replay_needs_a_dataset() -> None:
    with pytest.raises(UsageError, match="dataset=PATH is required"):
        make_driver("replay", {})
