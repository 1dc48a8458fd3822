"""``avg export``: recorded scenes -> a COCO folder for labelling tools (docs/annotate.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from avgcli.cli.common import (
    DatasetOpt,
    JsonOpt,
    cpu_settings,
    handle_errors,
    note,
    print_json,
    progress_bar,
)
from avgcli.pipeline.export import ExportConfig, run_export


def command(
    dataset: DatasetOpt,
    out_dir: Annotated[
        Path, typer.Option("--out", help="Export folder (images/, depth/, annotations.json).")
    ],
    format_: Annotated[
        str, typer.Option("--format", help="Annotation format: coco (detection).")
    ] = "coco",
    split: Annotated[
        str | None, typer.Option("--split", help="Only the scenes of this split (train/val/test).")
    ] = None,
    prelabel: Annotated[
        bool,
        typer.Option(
            "--prelabel",
            help="Unlabelled scenes get the grounding model's detections as drafts (score).",
        ),
    ] = False,
    model: Annotated[
        Path | None,
        typer.Option(
            "--model",
            help="With --prelabel: grounding model folder or key (default: the active one).",
        ),
    ] = None,
    min_score: Annotated[
        float, typer.Option("--min-score", help="With --prelabel: keep detections scoring this.")
    ] = 0.5,
    select: Annotated[
        int | None,
        typer.Option(
            "--select",
            help="With --prelabel: write only the K scenes the model is least sure of (highest "
            "summed entropy of its detection scores; docs/annotate.md), to label those first.",
        ),
    ] = None,
    json_: JsonOpt = False,
) -> None:
    """Export the data set's scenes for labelling: RGB frames, 16-bit depth (mm) and a COCO
    detection file with avg's attributes (contents, fill, colour, on_top_of, ...).

    Simulated and labelled scenes carry their true objects; unlabelled real scenes none, or
    with --prelabel the grounding model's candidate detections as drafts. Label them in
    CVAT / Label Studio / FiftyOne and read them back with
    `avg build-dataset --import-annotations FILE`.
    """
    with handle_errors():
        cpu_settings()
        cfg = ExportConfig(
            dataset=dataset, out=out_dir, format=format_, split=split, prelabel=prelabel,
            model=model, min_score=min_score, select=select,
        )  # fmt: skip
        with progress_bar("export", enabled=not json_) as update:
            result = run_export(cfg, progress=update)
        if json_:
            print_json(result)
            return
        note(
            f"exported {result['images']} scenes ({result['labelled']} labelled, "
            f"{result['prelabelled']} prelabelled, {result['unlabelled']} without annotations), "
            f"{result['annotations']} annotations -> {result['annotations_file']}"
        )
        if result["unlabelled"]:
            note("scenes without a layout: add --prelabel for drafts from the grounding "
                          "model")  # fmt: skip
