"""``avg drivers --check NAME``: connect to a driver's parts and report what each says.

A driver with a ``check(move=..., seconds=...)`` method (``ur``) reports per part (arm, hand,
camera, microphone) and the devices it found; any other driver gets the generic check:
connect, capture one frame, disconnect. Nothing moves unless ``move`` is set.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avgcli.drivers.base import DriverError
from avgcli.drivers.registry import make_driver
from avgcli.manifest.io import Dataset
from avgcli.manifest.paper import paper_manifest


@dataclass
class CheckConfig:
    driver: str
    driver_options: dict[str, Any] = field(default_factory=dict)
    move: bool = False
    dataset: Path | None = None
    seconds: float = 1.0


@dataclass
class CheckResult:
    driver: str
    parts: list[dict[str, Any]]
    devices: list[dict[str, Any]]

    @property
    def ok(self) -> bool:
        return all(p["ok"] for p in self.parts)

    @property
    def first_error(self) -> str | None:
        bad = [p for p in self.parts if not p["ok"]]
        return f"{bad[0]['part']}: {bad[0]['detail']}" if bad else None

    def to_json(self) -> dict[str, Any]:
        return {"driver": self.driver, "ok": self.ok, "parts": self.parts, "devices": self.devices}


def run_check(cfg: CheckConfig) -> CheckResult:
    """Check ``cfg.driver``; the data set (if given) supplies its driver options, camera and
    sample rate, else the paper's defaults."""
    if cfg.dataset is not None:
        m = Dataset.open(cfg.dataset).manifest
        base = dict(m.driver.options) if m.driver.name == cfg.driver else {}
    else:
        m, base = paper_manifest(), {}
    driver = make_driver(cfg.driver, {**base, **cfg.driver_options})
    driver.configure(sample_rate=m.audio.sample_rate, camera=m.camera, contents=m.content_names)
    check = getattr(driver, "check", None)
    if callable(check):
        out = check(move=cfg.move, seconds=cfg.seconds)
        return CheckResult(cfg.driver, out["parts"], out["devices"])
    try:
        driver.connect()
        frame = driver.capture()
        valid = float(np.mean(frame.depth > 0)) if frame.depth.size else 0.0
        h, w = frame.rgb.shape[:2]
        rows = [{"part": "camera", "backend": cfg.driver, "ok": True,
                 "detail": f"{w}x{h} frame, valid depth {valid:.1%}"}]
    except (DriverError, RuntimeError, OSError) as e:
        rows = [{"part": "driver", "backend": cfg.driver, "ok": False,
                 "detail": f"{type(e).__name__}: {e}"}]
    finally:
        driver.disconnect()
    return CheckResult(cfg.driver, rows, [])
