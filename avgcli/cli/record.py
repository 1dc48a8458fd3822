"""``avg record``: audio takes from a held bottle, or scene snapshots."""

from __future__ import annotations

import sys
from typing import Annotated

import typer
from rich.markup import escape

from avgcli.cli.common import (
    DatasetOpt,
    DriverOpt,
    DriverOptsOpt,
    JsonOpt,
    SeedOpt,
    console,
    handle_errors,
    note,
    print_json,
    progress_bar,
)
from avgcli.cli.view import RrdOpt, ViewOpt, ViewWebOpt, recording
from avgcli.drivers.registry import parse_options
from avgcli.errors import UsageError
from avgcli.pipeline.record import RecordConfig, RecordResult, run_record


def parse_fill(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return float(lo), float(hi)
    except ValueError:
        raise UsageError(f"--fill {text!r} is not LOW:HIGH, e.g. --fill 0.2:0.8") from None


def summary(result: RecordResult) -> None:
    state = "interrupted" if result.interrupted else "failed" if result.failed else "done"
    rate = result.audio_seconds / result.seconds if result.seconds > 0 else 0.0
    extra = f", {result.audio_seconds:.0f} s of audio ({rate:.0f}x real time)" if rate else ""
    note(
        f"record {state}: {len(result.written)} written, {result.skipped} skipped "
        f"in {result.seconds:.1f} s{extra} -> {result.dataset}"
    )


def command(
    dataset: DatasetOpt,
    obj: Annotated[
        list[str] | None, typer.Option("--object", "-o", help="Content to record (repeatable).")
    ] = None,
    action: Annotated[
        list[str] | None, typer.Option("--action", "-a", help="Action (repeatable; default: all).")
    ] = None,
    all_: Annotated[
        bool, typer.Option("--all", help="Every content x action with the manifest's takes.")
    ] = False,
    takes: Annotated[
        int | None, typer.Option("--takes", "-n", help="Takes per content x action.")
    ] = None,
    fill: Annotated[
        str | None, typer.Option("--fill", help="Fill range LOW:HIGH, fractions (default 0.2:0.8).")
    ] = None,
    scene: Annotated[
        int | None, typer.Option("--scene", help="Capture scenes of this type (1-6) instead.")
    ] = None,
    count: Annotated[
        int | None, typer.Option("--count", help="With --scene: how many (default: manifest's).")
    ] = None,
    split: Annotated[
        list[str] | None,
        typer.Option(
            "--split",
            help="With --scene: record only this split's scenes (train, val or test; "
            "repeatable). E.g. train scenes with --driver-opt render=random, test scenes plain.",
        ),
    ] = None,
    driver: DriverOpt = None,
    driver_opt: DriverOptsOpt = None,
    seed: SeedOpt = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Re-record items that exist.")
    ] = False,
    rrd: RrdOpt = None,
    view: ViewOpt = False,
    view_web: ViewWebOpt = False,
    new_object: Annotated[
        bool,
        typer.Option(
            "--new-object",
            help="Add an --object the manifest does not list as a new contents (then "
            "train-audio --init-from MODEL learns it; docs/lab.md).",
        ),
    ] = False,
    json_: JsonOpt = False,
) -> None:
    """Record audio takes (--object/--action or --all) or scene snapshots (--scene N).

    Finished takes are kept and skipped on re-run; Ctrl-C saves what is done. --rrd FILE.rrd
    logs each take's waveform, spectrogram and (ur driver) wrist speed for the Rerun viewer.
    """
    with handle_errors():
        if scene is not None and (obj or all_):
            raise UsageError("--scene captures scenes; drop --object/--all or drop --scene")
        if scene is not None and (rrd is not None or view or view_web):
            raise UsageError("--rrd/--view log audio takes; drop them with --scene")
        if obj and not new_object and scene is None and sys.stdin.isatty():
            from avgcli.manifest.io import Dataset
            from avgcli.pipeline.enrol import check_new

            new = check_new(Dataset.open(dataset).manifest, list(obj))
            if new and typer.confirm(f"add {', '.join(new)} to the data set's contents?"):
                new_object = True
        cfg = RecordConfig(
            dataset=dataset,
            objects=list(obj or []),
            actions=list(action or []),
            all=all_,
            takes=takes,
            fill=parse_fill(fill) if fill is not None else None,
            scene=scene,
            count=count,
            splits=list(split or []),
            driver=driver,
            driver_options=parse_options(list(driver_opt or [])),
            seed=seed,
            overwrite=overwrite,
            new_object=new_object,
        )
        with recording("avg record", rrd, view, view_web, blueprint="take") as session:
            if session is not None:
                from avgcli.view.takes import TakeRecorder

                cfg.observer = TakeRecorder(session.rec, session.rr)
            with progress_bar("record", enabled=True) as update:
                result = run_record(cfg, progress=update)
        summary(result)
        if json_:
            print_json(result.to_json())
        if result.interrupted:
            raise typer.Exit(130)
        if result.failed:
            console.print(f"[bold red]error:[/] driver fault: {escape(result.failed)}")
            raise typer.Exit(1)
