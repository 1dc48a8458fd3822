"""Finding drivers: the built-ins plus whatever is registered under ``avgcli.drivers``."""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from avgcli.drivers.base import Driver
from avgcli.errors import UsageError, unknown
from avgcli.manifest.schema import DriverSettings

GROUP = "avgcli.drivers"
BUILTIN = {
    "sim": "avgcli.drivers.sim:SimDriver",
    "replay": "avgcli.drivers.replay:ReplayDriver",
}


@dataclass(frozen=True)
class DriverInfo:
    name: str
    target: str  # "module:attr"
    source: str  # "built-in" or the distribution that registered it


def available() -> dict[str, DriverInfo]:
    """Every installed driver by name. Entry points may not override a built-in name."""
    found = {n: DriverInfo(n, t, "built-in") for n, t in BUILTIN.items()}
    for ep in entry_points(group=GROUP):
        if ep.name in BUILTIN:
            continue
        dist = getattr(ep, "dist", None)
        found[ep.name] = DriverInfo(ep.name, ep.value, dist.name if dist else "entry point")
    return found


def load_class(name: str) -> type[Driver]:
    """Import the driver class registered as ``name``."""
    infos = available()
    if name not in infos:
        raise unknown("driver", name, sorted(infos), "--driver")
    ep = EntryPoint(name=name, value=infos[name].target, group=GROUP)
    try:
        cls = ep.load()
    except Exception as e:  # a lab's package may fail to import for many reasons
        raise UsageError(f"driver {name!r} ({infos[name].target}) failed to load: {e}") from e
    if not (isinstance(cls, type) and issubclass(cls, Driver)):
        raise UsageError(f"driver {name!r} ({infos[name].target}) is not an avgcli Driver class")
    return cls


def parse_options(pairs: list[str]) -> dict[str, str]:
    """``["key=value", ...]`` from ``--driver-opt`` into a dict."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise UsageError(
                f"--driver-opt {pair!r} is not key=value (e.g. --driver-opt preset=clean)"
            )
        out[key.strip()] = value.strip()
    return out


def make_driver(name: str, options: dict[str, Any]) -> Driver:
    """Instantiate a driver; an option it rejects becomes a one-line usage error."""
    cls = load_class(name)
    try:
        return cls(options)
    except (ValueError, TypeError, KeyError) as e:
        raise UsageError(f"driver {name!r}: bad --driver-opt: {e}") from e


def driver_for(settings: DriverSettings, name: str | None, options: dict[str, Any]) -> Driver:
    """The driver a command should use: ``--driver`` or the manifest's default.

    The manifest's default options apply only to the manifest's own driver; ``--driver-opt``
    values override them.
    """
    chosen = name or settings.name
    base = dict(settings.options) if chosen == settings.name else {}
    return make_driver(chosen, {**base, **options})
