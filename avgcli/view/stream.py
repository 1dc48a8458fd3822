"""One Rerun recording going to an ``.rrd`` file and/or a viewer.

    session = open_session("avg run-task", rrd=Path("run.rrd"), view=None, blueprint=bp)
    session.rec.log(...)
    session.close()        # the .rrd appears (atomically) only here

``view``: ``"native"`` spawns the Rerun viewer (needs a display), ``"web"`` serves the web
viewer on this machine and prints its address; :meth:`Session.serve` then keeps it up.
"""

from __future__ import annotations

import contextlib
import os
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import quote

from avgcli.errors import UsageError
from avgcli.fsio import atomic_path
from avgcli.view import import_rerun

VIEWS = ("native", "web")
GRPC_PORT = 9876  # the Rerun defaults; the web viewer listens on this machine only
WEB_PORT = 9090
#: How long ``--view-web`` keeps serving after the run unless stopped with Ctrl-C
#: (``AVG_VIEW_SERVE_S`` overrides).
SERVE_S = 3600.0


def check_rrd_path(rrd: Path | None) -> None:
    """Refuse a bad ``--rrd`` before anything runs."""
    if rrd is None:
        return
    if rrd.suffix != ".rrd":
        raise UsageError(f"--rrd {rrd}: name the recording FILE.rrd")
    if rrd.is_dir():
        raise UsageError(f"--rrd {rrd} is a folder; give a file name such as run.rrd")
    if not rrd.parent.exists():
        raise UsageError(f"--rrd {rrd}: folder {rrd.parent} does not exist; create it first")


class Session:
    """A recording stream with its sinks; :meth:`close` flushes and publishes the file."""

    def __init__(
        self,
        app_id: str,
        rrd: Path | None,
        view: str | None,
        blueprint: Any = None,
        recording_id: str | None = None,
        say: Callable[[str], None] | None = None,
    ) -> None:
        if view not in (None, *VIEWS):
            raise UsageError(f"--view {view!r}: use native or web")
        if rrd is None and view is None:
            raise UsageError("give --rrd FILE.rrd, --view or --view-web")
        check_rrd_path(rrd)
        rr = import_rerun()
        self.rr = rr
        self.view = view
        self.url: str | None = None
        self._say = say or (lambda s: None)
        self._file: contextlib.ExitStack | None = None
        self.rrd = rrd
        self.rec = rr.RecordingStream(app_id, recording_id=recording_id or str(uuid.uuid4()))
        self.rec.set_log_time_enabled(False)  # only avg's timelines: a replay is the same
        self.rec.set_log_tick_enabled(False)
        sinks: list[Any] = []
        if rrd is not None:
            self._file = contextlib.ExitStack()
            tmp = self._file.enter_context(atomic_path(rrd))
            sinks.append(rr.FileSink(str(tmp)))
        server = None
        if view == "native":
            self.rec.spawn(connect=False, hide_welcome_screen=True)
            sinks.append(rr.GrpcSink())
        elif view == "web":
            server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=GRPC_PORT)
            sinks.append(server)
        self.rec.set_sinks(*sinks, default_blueprint=blueprint)
        if server is not None:
            rr.serve_web_viewer(web_port=WEB_PORT, open_browser=False, connect_to=server.uri)
            self.url = f"http://127.0.0.1:{WEB_PORT}/?url={quote(server.uri, safe='')}"
            self._say(f"web viewer: {self.url}")

    def close(self, ok: bool = True) -> None:
        """Flush everything; the ``.rrd`` replaces ``rrd`` atomically (dropped if not ``ok``)."""
        self.rec.flush(timeout_sec=30.0)
        if self.view != "web":
            self.rec.disconnect()
        if self._file is not None:
            if ok:
                self._file.close()
            else:
                self._file.__exit__(RuntimeError, RuntimeError("aborted"), None)
            self._file = None

    def serve(self, seconds: float | None = None) -> None:
        """Keep the web viewer's data served until Ctrl-C or ``seconds`` pass."""
        if self.view != "web":
            return
        if seconds is None:
            seconds = float(os.environ.get("AVG_VIEW_SERVE_S", SERVE_S))
        self._say(
            f"serving the recording for the web viewer; Ctrl-C to stop (at most {seconds:.0f} s)"
        )
        end = time.monotonic() + seconds
        with contextlib.suppress(KeyboardInterrupt):
            while time.monotonic() < end:
                time.sleep(0.5)
        self.rec.disconnect()
