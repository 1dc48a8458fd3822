"""``avg eval-offline``: the paper's offline tables (Table I audio; Table III grounding)."""

from __future__ import annotations

import sys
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
from avgcli.pipeline.eval_audio import EvalAudioConfig, run_eval_audio


def command(
    dataset: DatasetOpt = Path("datasets/paper"),
    audio_only: Annotated[
        bool, typer.Option("--audio-only", help="Only Table I (the sound classifier).")
    ] = False,
    grounding_only: Annotated[
        bool, typer.Option("--grounding-only", help="Only Table III (visual grounding).")
    ] = False,
    scene: Annotated[
        int | None, typer.Option("--scene", help="Grounding: only this scene type.")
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
    json_: JsonOpt = False,
) -> None:
    """Print the paper's offline tables for a data set's test split and write a report.

    --audio-only: Table I (rows: contents and Average; columns: all actions, Pitch, Yaw, Roll,
    Shake), report.md / report.json, a confusion matrix and a per-action chart.
    """
    with handle_errors():
        pin_threads()
        if audio_only and grounding_only:
            fail("--audio-only and --grounding-only exclude each other; pick one", 2)
        if not audio_only:
            what = "--grounding-only" if grounding_only else "the full evaluation (Table I + III)"
            fail(
                f"{what} is not built yet in this version of avg; use --audio-only for Table I",
                3,
            )
        if scene is not None:
            fail("--scene goes with the grounding evaluation, not with --audio-only", 2)
        if split not in ("train", "val", "test"):
            fail(f"--split {split!r}: use train, val or test", 2)
        cfg = EvalAudioConfig(
            dataset=dataset,
            model=model,
            report=report,
            compare=compare,
            split=split,
            method=method,
        )
        with progress_bar("eval-offline", enabled=not json_ and sys.stderr.isatty()) as update:
            result = run_eval_audio(cfg, progress=update)
        md = result.pop("markdown")
        if json_:
            print_json(result)
            return
        out.print(md)
        console.print(f"report -> {result['report_dir']}/report.md")
