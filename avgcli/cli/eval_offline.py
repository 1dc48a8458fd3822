"""``avg eval-offline``: the paper's offline tables (Table I audio; Table III grounding)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from avgcli.cli.common import (
    CalibrateOpt,
    ConfidenceOpt,
    DatasetOpt,
    DeviceOpt,
    JsonOpt,
    MaxActionsOpt,
    UnknownOpt,
    cpu_settings,
    fail,
    handle_errors,
    note,
    print_json,
    progress_bar,
)
from avgcli.cli.view import RrdOpt, ViewOpt, ViewWebOpt, recording
from avgcli.pipeline.systems import ListenSettings


def command(
    dataset: DatasetOpt,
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
        typer.Option(
            "--compare",
            help="The paper's system vs ours side by side: Table I of the paper-recipe and "
            "best models; without --audio-only also Table III of both systems on the same "
            "instructions and clips.",
        ),
    ] = False,
    paper_model: Annotated[
        str | None,
        typer.Option(
            "--paper-model",
            help="--compare: the paper system's audio model (default: the newest paper-recipe "
            "model; --model sets ours, default: the newest best-recipe model).",
        ),
    ] = None,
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
    rrd: RrdOpt = None,
    view: ViewOpt = False,
    view_web: ViewWebOpt = False,
    bench: Annotated[
        bool,
        typer.Option(
            "--bench",
            help="Also evaluate on the bench set: --bench-scale times the test split, recorded "
            "from fresh seeds into DATASET/bench/ on the first run (docs/task.md).",
        ),
    ] = False,
    bench_scale: Annotated[
        int, typer.Option("--bench-scale", help="--bench: times the test split.")
    ] = 10,
    bench_seed: Annotated[
        int | None,
        typer.Option(
            "--bench-seed",
            help="--bench: another bench set from this seed, in DATASET/bench-seedN/ "
            "(default: one derived from the data set's seed, in DATASET/bench/).",
        ),
    ] = None,
    shift: Annotated[
        bool,
        typer.Option(
            "--shift",
            help="Also score the grounding model on test scenes of the shifted look "
            "(render=shift: other tables, light, blur, camera pose, look-alike cans), recorded "
            "from a fresh seed into DATASET/shift/ on the first run; prints the drop per scene "
            "type (docs/sim.md). Simulator data sets only.",
        ),
    ] = False,
    shift_seed: Annotated[
        int | None,
        typer.Option(
            "--shift-seed",
            help="--shift: another shift set from this seed, in DATASET/shift-seedN/.",
        ),
    ] = None,
    phrasings: Annotated[
        Path | None,
        typer.Option(
            "--phrasings",
            help="Re-word the test instructions with the phrasings in this file "
            "(TYPE<TAB>TEMPLATE a line; docs/grounding.md).",
        ),
    ] = None,
    same_grounding: Annotated[
        bool,
        typer.Option(
            "--same-grounding",
            help="--compare: the paper's system grounds as ours does (with the relation, bowl "
            "and height checks), so the difference is the listening's alone.",
        ),
    ] = False,
    hold_out: Annotated[
        str | None,
        typer.Option(
            "--hold-out",
            help="--audio-only: --model was trained without this contents (train-audio "
            "--hold-out); report how often its bottles, and the known ones, are called unknown.",
        ),
    ] = None,
    confidence: ConfidenceOpt = None,
    max_actions: MaxActionsOpt = None,
    calibrate: CalibrateOpt = None,
    unknown: UnknownOpt = None,
    device: DeviceOpt = "cpu",
    json_: JsonOpt = False,
) -> None:
    """Print the paper's offline tables for a data set's test split and write a report.

    Without flags: Table I, the grounding metrics (TRA per scene type, held-out phrasings,
    COCO mAP@[.5:.95] and mAP@0.5 via pycocotools) and Table III (TRA, ARA, OTSR per scene
    type, via the replay driver), one report.
    --audio-only: Table I (rows: contents and Average; columns: all actions, Pitch, Yaw, Roll,
    Shake), with a confusion matrix and a per-action chart. --grounding-only: the grounding
    metrics with example images. --scene N: Table III for scene type N only. --compare: the
    paper's system (paper-recipe model, four actions, majority vote) and ours (best model,
    active listening) side by side. Every figure has its 95 % interval (docs/task.md).
    --rrd FILE.rrd: the grounding test scenes with predicted and true boxes, right and wrong
    side by side.
    """
    with handle_errors():
        cpu_settings()
        from avgcli.manifest.schema import SPLITS
        from avgcli.pipeline.eval_offline import EvalOfflineConfig, run_eval_offline

        if split not in SPLITS:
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
            paper_model=paper_model,
            bench=bench,
            bench_scale=bench_scale,
            bench_seed=bench_seed,
            phrasings=phrasings,
            hold_out=hold_out,
            shift=shift,
            shift_seed=shift_seed,
            listen=ListenSettings(confidence, max_actions, calibrate, unknown=unknown),
            same_grounding=same_grounding,
            device=device,
        )
        if (rrd is not None or view or view_web) and (audio_only or scene is not None):
            fail("--rrd/--view log the grounding test scenes; drop --audio-only/--scene", 2)
        with recording("avg eval-offline", rrd, view, view_web, blueprint="eval") as session:
            if session is not None:
                from avgcli.view.scenes import SceneRecorder

                cfg.observer = SceneRecorder(session.rec, session.rr)
            with progress_bar("eval-offline", enabled=not json_) as update:
                result = run_eval_offline(cfg, progress=update)
        md = result.pop("markdown")
        if json_:
            print_json(result)
            return
        note(md, stdout=True)
        note(f"report -> {result['report_dir']}/report.md")
