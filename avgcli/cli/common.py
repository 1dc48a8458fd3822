"""What every command shares: error reporting, JSON output, progress bars, common options."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from avgcli.errors import AvgError
from avgcli.fsio import finite
from avgcli.manifest.io import default_dataset

console = Console(stderr=True, highlight=False)
out = Console(highlight=False, soft_wrap=True)

_state: dict[str, bool] = {"debug": False}

# -- shared options ------------------------------------------------------------------------
DatasetOpt = Annotated[
    Path,
    typer.Option(
        "--dataset",
        "-d",
        help="Data set folder (holds manifest.json).",
        default_factory=default_dataset,
        show_default="$AVG_DATASET, else the one `make demo` built, else datasets/paper",
    ),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Random seed (default: manifest's).")]
DriverOpt = Annotated[
    str | None,
    typer.Option("--driver", help="Driver name (see `avg drivers`; default: manifest's)."),
]
DriverOptsOpt = Annotated[
    list[str] | None,
    typer.Option("--driver-opt", help="Driver option key=value (repeatable)."),
]
DeviceOpt = Annotated[
    str,
    typer.Option("--device", help="Torch device: cpu, cuda, cuda:N or auto (cuda if present)."),
]
ConfidenceOpt = Annotated[
    float | None,
    typer.Option(
        "--confidence",
        help="Active listening stops on a bottle once P(target) or P(not target) reaches P "
        "(0.5 < P < 1; default: the manifest's audio.active_threshold).",
    ),
]
MaxActionsOpt = Annotated[
    int | None,
    typer.Option(
        "--max-actions",
        help="Active listening performs at most N sound-making actions per bottle, an action "
        "again once N > 4 (default: the manifest's audio.active_max_actions).",
    ),
]
CalibrateOpt = Annotated[
    bool | None,
    typer.Option(
        "--calibrate/--no-calibrate",
        help="Active listening: temperature-scale the model's posteriors, fitted on the "
        "validation split (default: the manifest's audio.active_calibrate).",
        show_default=False,
    ),
]
UnknownOpt = Annotated[
    bool | None,
    typer.Option(
        "--unknown/--no-unknown",
        help="Active listening: put back a bottle it would take whose sound fits none of the "
        "known contents, and say so (default: the manifest's audio.unknown_check).",
        show_default=False,
    ),
]
ResumeOpt = Annotated[
    bool, typer.Option("--resume", help="Continue from the model folder's checkpoint.")
]


def is_main_rank() -> bool:
    """True in a plain run and on rank 0 under torchrun: the process that prints and writes."""
    return int(os.environ.get("RANK", "0")) == 0


def set_debug(value: bool) -> None:
    _state["debug"] = value


# -- text that is not markup ------------------------------------------------------------------
# Rich reads "[word]" as a style tag and drops it ("pip install -e '.[ur]'" would print as
# "pip install -e '.'"): every message, cell or description that is not markup goes out
# through one of these, or through rich.markup.escape inside a string that is markup.
def note(message: object, *, stdout: bool = False) -> None:
    """Print ``message`` as it is (no markup, no emoji codes) on stderr, or on stdout."""
    (out if stdout else console).print(str(message), markup=False, emoji=False)


def warn(message: object) -> None:
    """A ``warning:`` line on stderr; ``message`` is printed as it is."""
    console.print(f"[yellow]warning:[/] {escape(str(message))}", emoji=False)


def plain(value: object) -> Text:
    """``value`` as literal rich text: a table cell or title that keeps its brackets."""
    return value if isinstance(value, Text) else Text(str(value))


def add_row(table: Table, *cells: object) -> None:
    """``table.add_row`` with every cell literal (a :class:`Text` cell keeps its style)."""
    table.add_row(*(plain(c) for c in cells))


def fail(message: str, code: int = 2) -> NoReturn:
    # escaped: a message quoting "[x, y, w, h]" or a path with brackets is not rich markup
    console.print(f"[bold red]error:[/] {escape(message)}", markup=True, highlight=False,
                  soft_wrap=True)  # fmt: skip
    raise typer.Exit(code)


@contextlib.contextmanager
def handle_errors() -> Iterator[None]:
    """Turn any error into one line on stderr and a non-zero exit; ``--debug`` re-raises."""
    try:
        yield
    except typer.Exit:
        raise
    except AvgError as e:
        if _state["debug"]:
            raise
        fail(str(e), e.exit_code)
    except KeyboardInterrupt:
        if _state["debug"]:
            raise
        fail("interrupted", 130)
    except Exception as e:
        if _state["debug"]:
            raise
        from avgcli.errors import DiskFullError

        # a full disk met by a writer outside avgcli.fsio (open(), soundfile, pyarrow): the
        # folder of the file it names, if it names one
        full = DiskFullError.from_os_error(e) or DiskFullError.from_os_error(e.__cause__)
        if full is not None:
            fail(str(full), full.exit_code)
        fail(f"{type(e).__name__}: {e} (run `avg --debug ...` for the traceback)", 1)


def print_json(obj: Any) -> None:
    """Print ``obj`` as one strict JSON object: an undefined figure (NaN, inf) is ``null``."""
    text = json.dumps(finite(obj), indent=2, default=str, allow_nan=False)
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def cpu_settings() -> None:
    """One torch thread (small models run fastest on one here; AVG_THREADS overrides) and
    denormals flushed to zero (:func:`avgcli.compute.cpu_math`)."""
    from avgcli.compute import cpu_math

    cpu_math(int(os.environ.get("AVG_THREADS", "1")))


@contextlib.contextmanager
def progress_bar(label: str, enabled: bool = True) -> Iterator[Callable[[int, int, str], None]]:
    """A rich progress bar on stderr, fed by ``update(done, total, description)``.

    The bar appears at the first update, so a command that fails its input checks prints
    only its error line, and only when stderr is a terminal, so logs and pipes stay clean.
    """
    if not enabled or not sys.stderr.isatty():
        yield lambda done, total, desc: None
        return
    bar = Progress(
        TextColumn("{task.fields[label]}", style="bold", markup=False),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.description}", markup=False),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )
    task = bar.add_task("", total=None, label=label)
    started = False

    def update(done: int, total: int, desc: str) -> None:
        nonlocal started
        if not started:
            bar.start()
            started = True
        bar.update(task, completed=done, total=total, description=desc)

    try:
        yield update
    finally:
        if started:
            bar.stop()
