"""``avg eval-offline``: the paper's offline tables (Table I audio; Table III grounding)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from avgcli.cli.common import (
    DatasetOpt,
    JsonOpt,
    console,
    fail,
    handle_errors,
    out,
    pin_threads,
    print_json,
    progress_bar,
)


def command(
    dataset: DatasetOpt = Path("datasets/paper"),
    audio_only: Annotated[
        bool, typer.Option("--audio-only", help="Only Table I (the sound classifier).")
    ] = False,
    grounding_only: Annotated[
        bool, typer.Option("--grounding-only", help="Only the grounding metrics (TRA, mAP).")
    ] = False,
    scene: Annotated[
        int | None, typer.Option("--scene", help="Table III for this scene type only.")
    ] = None,
    model: Annotated[
        str | None,
        typer.Option(
            "--model", help="Model key in the manifest or model folder (default: active)."
        ),
    ] = None,
    report: Annotated[
        Path | None,
        typer.Option("--report", help="Report folder (default: DATASET/reports/eval-offline)."),
    ] = None,
    compare: Annotated[
        bool,
        typer.Option("--compare", help="With --audio-only: paper recipe vs best, side by side."),
    ] = False,
    split: Annotated[str, typer.Option("--split", help="Split to evaluate.")] = "test",
    method: Annotated[
        str | None,
        typer.Option("--method", help="Bottle decision: vote or fusion (default: the model's)."),
    ] = None,
    grounding_model: Annotated[
        Path | None,
        typer.Option("--grounding-model", help="Grounding model folder (default: active)."),
    ] = None,
    limit: Annotated[
        int | None,
        typer.Option("--limit", help="Table III: at most this many instructions per scene type."),
    ] = None,
    phrasings: Annotated[
        Path | None,
        typer.Option(
            "--phrasings",
            help="Re-word the test instructions with the phrasings in this file "
            "(TYPE<TAB>TEMPLATE a line; docs/grounding.md).",
        ),
    ] = None,
    json_: JsonOpt = False,
) -> None:
    """Print the paper's offline tables for a data set's test split and write a report.

    Without flags: Table I, the grounding metrics (TRA per scene type, held-out phrasings,
    mAP@0.5) and Table III (TRA, ARA, OTSR per scene type, via the replay driver), one report.
    --audio-only: Table I (rows: contents and Average; columns: all actions, Pitch, Yaw, Roll,
    Shake), with a confusion matrix and a per-action chart. --grounding-only: the grounding
    metrics with example images. --scene N: Table III for scene type N only.
    """
    with handle_errors():
        pin_threads()
        from avgcli.pipeline.eval_offline import EvalOfflineConfig, run_eval_offline

        if split not in ("train", "val", "test"):
            fail(f"--split {split!r}: use train, val or test", 2)
        cfg = EvalOfflineConfig(
            dataset=dataset,
            audio_only=audio_only,
            grounding_only=grounding_only,
            scene=scene,
            model=model,
            grounding_model=grounding_model,
            report=report,
            compare=compare,
            split=split,
            method=method,
            limit=limit,
            phrasings=phrasings,
        )
        with progress_bar("eval-offline", enabled=not json_) as update:
            result = run_eval_offline(cfg, progress=update)
        md = result.pop("markdown")
        if json_:
            print_json(result)
            return
        out.print(md)
        console.print(f"report -> {result['report_dir']}/report.md")
