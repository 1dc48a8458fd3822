"""Rerun recordings of avg's runs (the optional ``[view]`` extra, ``rerun-sdk``).

* :mod:`avgcli.view.recorder`: :class:`RunRecorder`, a trace observer that logs a run-task
  as it happens (camera, boxes, attention, clips, beliefs, decisions);
* :mod:`avgcli.view.trace_to_rrd`: the same recording from a saved trace folder (``avg view``);
* :mod:`avgcli.view.takes`: ``avg record --rrd``; :mod:`avgcli.view.scenes`: ``avg eval-offline
  --rrd``; :mod:`avgcli.view.paths`: every entity path and timeline in one place;
* :mod:`avgcli.view.readback`: what a saved ``.rrd`` holds (entities, rows, time points).

Rerun is imported lazily, only through :func:`import_rerun`, so avg works without it.
"""

from __future__ import annotations

import os
from typing import Any

from avgcli.errors import UsageError

INSTALL_HINT = "pip install -e '.[view]'"


def disable_rerun_analytics() -> None:
    """Switch off Rerun's usage reporting for this process and the viewers it starts.

    Rerun 0.41 reads no variable of its own to opt out (its docs name ``rerun analytics
    disable``, which edits a per-user config file); its analytics pipeline turns itself off
    when ``CI`` is set (re_analytics, ``native/pipeline.rs``), and ``FORCE_RERUN_ANALYTICS``
    forces it on. So: set ``CI``, drop ``FORCE_RERUN_ANALYTICS``. Must run before the import.
    """
    os.environ.setdefault("CI", "1")
    os.environ.pop("FORCE_RERUN_ANALYTICS", None)


def rerun_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("rerun") is not None


def import_rerun(flag: str = "--rrd/--view") -> Any:
    """The ``rerun`` module, with usage reporting off.

    Raises:
        UsageError: rerun-sdk is not installed (one line naming the package; exit 2).
    """
    if not rerun_available():
        raise UsageError(f"{flag} needs the Rerun SDK (rerun-sdk); install it: {INSTALL_HINT}")
    disable_rerun_analytics()
    import rerun

    return rerun
