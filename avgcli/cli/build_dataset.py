"""``avg build-dataset``: recordings -> Parquet tables (audio; scenes and instructions)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from avgcli.cli.common import (
    DatasetOpt,
    JsonOpt,
    console,
    handle_errors,
    out,
    print_json,
    progress_bar,
)
from avgcli.pipeline.build_dataset import BuildDatasetConfig, instruction_lines, run_build_dataset


def command(
    dataset: DatasetOpt,
    import_audio: Annotated[
        Path | None,
        typer.Option("--import-audio", help="Import WAV/FLAC recordings from this folder first."),
    ] = None,
    pattern: Annotated[
        str | None,
        typer.Option(
            "--pattern",
            help="File name pattern with {object}, {take}, {action}: '{object}_{take}.wav'.",
        ),
    ] = None,
    action: Annotated[
        str | None,
        typer.Option("--action", help="Action of the imported clips when the pattern has none."),
    ] = None,
    import_annotations: Annotated[
        Path | None,
        typer.Option(
            "--import-annotations",
            help="Labelled COCO file (CVAT, Label Studio, FiftyOne) whose layouts to import "
            "first (docs/annotate.md).",
        ),
    ] = None,
    images: Annotated[
        Path | None,
        typer.Option("--images", help="Folder of its images (default: the file's folder)."),
    ] = None,
    only: Annotated[
        str | None,
        typer.Option(
            "--only",
            help="Build one kind of table alone: audio (tables/audio.parquet) or scenes (the "
            "scene and instruction tables); the others stay as they are. Lets audio training "
            "start while scenes are still being recorded.",
        ),
    ] = None,
    json_: JsonOpt = False,
) -> None:
    """Build the data set's tables: tables/audio.parquet (and scene tables when available).

    Splits are deterministic, grouped by take and stratified by content x action.
    --import-annotations FILE first writes the layouts of labelled scenes (COCO from CVAT,
    Label Studio or FiftyOne; checked, nothing written on any error; a warning when images
    had no depth). Prints the instructions per split; a split whose few scenes cannot fill
    its instruction quota without repeating a sentence gets each distinct one once
    (docs/annotate.md).
    """
    with handle_errors():
        cfg = BuildDatasetConfig(
            dataset=dataset, import_audio=import_audio, pattern=pattern, action=action,
            import_annotations=import_annotations, images=images, only=only,
        )  # fmt: skip
        with progress_bar("build-dataset", enabled=not json_) as update:
            result = run_build_dataset(
                cfg, progress=update, note=lambda s: console.print(escape(s), soft_wrap=True)
            )
        if json_:
            print_json(result)
        else:
            for name, t in result["tables"].items():
                out.print(escape(f"{name}: {t['rows']} rows -> {t['path']}"))
                if name == "instructions":
                    for line in instruction_lines(t):
                        out.print(escape(line))
